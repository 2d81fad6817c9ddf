"""The digital twin: a physical model of the rig and an emulation of its firmware.

One :class:`~cdmsense.sim.world.TwinWorld` holds the CDM, both RFS, the racks and encoders and
the actuators; :class:`~cdmsense.sim.firmware.TwinFirmware` speaks serial protocol v1 about it;
:class:`~cdmsense.sim.driver.FirmwareDriver` runs that firmware on a clock against a transport:
a real pseudo-terminal (:mod:`cdmsense.sim.pty`) or an in-process port
(:mod:`cdmsense.sim.inprocess`). See ``docs/simulator.md``.
"""

from cdmsense.sim.driver import FirmwareDriver
from cdmsense.sim.firmware import TwinFirmware
from cdmsense.sim.inprocess import InProcessPortOpener, InProcessTwin, running_inprocess_twin
from cdmsense.sim.params import TwinParams
from cdmsense.sim.pty import PtyTwin
from cdmsense.sim.service import run_sim_rig, run_sim_rig_forever, sim_rig_behind_pty
from cdmsense.sim.world import Pose2D, TwinWorld

__all__ = [
    "FirmwareDriver",
    "InProcessPortOpener",
    "InProcessTwin",
    "Pose2D",
    "PtyTwin",
    "TwinFirmware",
    "TwinParams",
    "TwinWorld",
    "run_sim_rig",
    "run_sim_rig_forever",
    "running_inprocess_twin",
    "sim_rig_behind_pty",
]
