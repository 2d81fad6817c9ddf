"""The service: builds the daemon's parts from settings and supervises their tasks.

Hardware is chosen here, once, at construction (the twin behind a pseudo-terminal, or a real
port); nothing above or below asks whether it is simulated.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol

from cdmsense import __version__
from cdmsense.bus import Hub
from cdmsense.config import Settings
from cdmsense.rig.errors import RigError
from cdmsense.rig.link import LinkEvent, RigLink
from cdmsense.rig.port import PortOpener
from cdmsense.rig.serial_port import SerialPortOpener

log = logging.getLogger(__name__)

SHUTDOWN_TIMEOUT_S = 5.0

BackgroundFactory = Callable[[], Coroutine[Any, Any, None]]


class Background(Protocol):
    """Something the supervisor runs for the daemon's lifetime (the twin, the camera, ...)."""

    async def run(self) -> None: ...


@dataclass
class Services:
    """Everything the API needs, and the supervisor that runs it."""

    settings: Settings
    rig: RigLink
    hub: Hub = field(default_factory=Hub)
    background: list[tuple[str, BackgroundFactory]] = field(default_factory=list)
    store: Any = None
    trials: Any = None
    camera: Any = None
    estimator: Any = None
    started: asyncio.Event = field(default_factory=asyncio.Event)
    version: str = __version__

    async def run(self) -> None:
        """Run every task until cancelled; one TaskGroup owns them all."""
        try:
            async with asyncio.TaskGroup() as tg:
                for name, factory in self.background:
                    tg.create_task(factory(), name=name)
                tg.create_task(self.rig.run(), name="rig-link")
                tg.create_task(self._configure_rig_on_connect(), name="rig-config")
                self.started.set()
        finally:
            self.started.clear()

    async def _configure_rig_on_connect(self) -> None:
        """Forward link events to the hub; set the sample rate each time the rig (re)connects."""
        with self.rig.subscribe_events() as events:
            async for event in events:
                self.hub.publish("rig", _event_payload(event))
                if event.kind in ("connected", "firmware_reset"):
                    try:
                        await self.rig.set_rate(self.settings.sample_rate_hz)
                    except RigError as exc:
                        log.warning("could not set the rig's sample rate: %s", exc)

    def status(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "rig": self.rig.status(),
            "camera": None if self.camera is None else self.camera.status(),
            "model": None if self.estimator is None else self.estimator.status(),
            "trial": None if self.trials is None else self.trials.status(),
            "clients": {"events": self.hub.subscriber_count},
        }


def _event_payload(event: LinkEvent) -> dict[str, Any]:
    return {"kind": event.kind, "detail": event.detail, "t": event.t}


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


async def supervise(services: Services) -> asyncio.Task[None]:
    """Start the supervisor task and wait until it has started everything."""
    task = asyncio.create_task(services.run(), name="supervisor")
    started = asyncio.create_task(services.started.wait())
    await asyncio.wait({task, started}, return_when=asyncio.FIRST_COMPLETED)
    if task.done():
        started.cancel()
        task.result()
    return task


async def shutdown(task: asyncio.Task[None]) -> None:
    """Cancel the supervisor and wait for it, bounded in time."""
    task.cancel("daemon shutting down")
    with contextlib.suppress(asyncio.CancelledError):
        try:
            async with asyncio.timeout(SHUTDOWN_TIMEOUT_S):
                await task
        except TimeoutError:
            log.error("tasks did not stop within %.0f s", SHUTDOWN_TIMEOUT_S)
