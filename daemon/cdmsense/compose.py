"""The composition root: choose the hardware from the settings and wire the daemon together.

This is the one place that knows whether the rig and the camera are real or the twin; nothing
above or below it asks.
"""

from __future__ import annotations

from cdmsense.config import Settings
from cdmsense.rig.link import RigLink
from cdmsense.rig.port import PortOpener
from cdmsense.rig.serial_port import SerialPortOpener
from cdmsense.service import BackgroundFactory, Services


def build_services(settings: Settings) -> Services:
    """Choose the hardware from the settings and wire the daemon's parts together."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    background: list[tuple[str, BackgroundFactory]] = []
    opener: PortOpener
    if settings.rig == "sim":
        from cdmsense.sim.service import sim_rig_behind_pty

        link_path, twin_run = sim_rig_behind_pty(settings.data_dir / "sim-rig.tty",
                                                 seed=settings.sim_seed,
                                                 time_scale=settings.sim_time_scale)

        async def run_twin() -> None:
            await twin_run()

        background.append(("sim-rig", run_twin))
        opener = SerialPortOpener(str(link_path), settings.baudrate)
    else:
        opener = SerialPortOpener(settings.rig, settings.baudrate)
    return Services(settings=settings, rig=RigLink(opener), background=background)


