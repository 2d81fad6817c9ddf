"""The composition root: choose the hardware from the settings and wire the daemon together.

This is the one place that knows whether the rig and the camera are real, a recording or the
twin; nothing above or below it asks. :func:`build_services` builds every part once, with its
concrete type, into an immutable :class:`~cdmsense.service.Services`.

Tests and tools that bring their own rig (an in-process twin on a fast clock) or their own
camera source say so with :class:`Choices`; everything else is wired exactly as in production.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cdmsense.bus import Hub
from cdmsense.camera.factory import CameraConfigError, source_from_option
from cdmsense.camera.grabber import Backoff
from cdmsense.camera.source import FrameSource
from cdmsense.camera_service import CameraService
from cdmsense.clock import Clock, MonotonicClock
from cdmsense.config import Settings
from cdmsense.estimator import Estimator
from cdmsense.estimator.estimator import PREFERRED, PREFERRED_WITHOUT_CAMERA
from cdmsense.estimator.install import STAGING_PREFIX
from cdmsense.estop import STATE_FILENAME, EStopLatch
from cdmsense.recording import Recorder
from cdmsense.recording.rebuild import ReplayRows
from cdmsense.recording.replay import ReplaySession, load_replay
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.port import PortOpener
from cdmsense.rig.serial_port import SerialPortOpener
from cdmsense.service import BackgroundFactory, Services
from cdmsense.shape import ShapeStream
from cdmsense.shape.fusion import ReadingModel
from cdmsense.shape.scan_mode import SCAN_MODEL_FILE, ScanMode
from cdmsense.signals import SignalHistory
from cdmsense.sim.camera_render import (
    CameraRenderer,
    CameraScene,
    scene_from_shape,
    whole_cdm_lens,
)
from cdmsense.store import Store
from cdmsense.store.datadir import DataDirLock
from cdmsense.store.leftovers import remove_leftovers
from cdmsense.trials import RunnerConfig, TrialManager
from cdmsense.trials.archive import TEMP_PREFIX
from cdmsense.trials.identity import Identity

if TYPE_CHECKING:
    from cdmsense.live.foxglove_bridge import FoxgloveBridge
    from cdmsense.sim.world import TwinWorld

log = logging.getLogger(__name__)

__all__ = ["CameraConfigError", "Choices", "RigParts", "TwinScene", "build_services"]

Tasks = tuple[tuple[str, BackgroundFactory], ...]


@dataclass(frozen=True, slots=True)
class RigParts:
    """The rig as the settings choose it: how to open its port, what runs beside it."""

    opener: PortOpener
    background: Tasks = ()
    identity: Identity | None = None
    world: TwinWorld | None = None  # the twin's world when the rig is the twin (its camera)
    clock: Clock | None = None  # the twin's clock, which trials share when it is sped up
    replay: ReplaySession | None = None  # when the rig is a recording
    timing: LinkTiming | None = None


CameraSourceChoice = Callable[["TwinScene | None"], FrameSource | None]


@dataclass(frozen=True, slots=True)
class Choices:
    """What the settings would choose, given instead (tests and tools); ``None``: as settings."""

    rig: RigParts | None = None
    camera_source: CameraSourceChoice | None = None
    camera_backoff: Backoff | None = None
    runner: RunnerConfig | None = None


# --- the rig ----------------------------------------------------------------------------------


def _replay_rig(settings: Settings, path: Path) -> RigParts:
    session = load_replay(path, settings.replay_speed)
    return RigParts(session.opener, identity=lambda: {"rig": {"kind": "replay",
                                                              "file": str(path)}},
                    replay=session)


def _rig_from_settings(settings: Settings) -> RigParts:
    if settings.replay_file is not None:
        return _replay_rig(settings, settings.replay_file)
    if settings.rig != "sim":
        return RigParts(SerialPortOpener(settings.rig, settings.baudrate),
                        identity=lambda: {"rig": {"port": settings.rig, "kind": "serial"}})
    from cdmsense.sim.params import TwinParams
    from cdmsense.sim.service import build_pty_twin

    twin_overrides: dict[str, Any] = {}
    if settings.sim_obstacle_mm is not None:
        twin_overrides["obstacle_mm"] = tuple(settings.sim_obstacle_mm)
    if settings.sim_watchdog_s is not None:
        twin_overrides["watchdog_s"] = settings.sim_watchdog_s
    params = TwinParams.profile(settings.sim_profile, settings.sim_seed, **twin_overrides)
    clock = MonotonicClock(scale=settings.sim_time_scale)
    twin = build_pty_twin(settings.data_dir / "sim-rig.tty", params, clock)
    twin.open()
    assert twin.link is not None

    async def run_twin() -> None:
        await twin.run()

    def identity() -> dict[str, Any]:
        return {"rig": {"kind": "digital twin", "time_scale": settings.sim_time_scale},
                "twin_parameters": dataclasses.asdict(params)}

    return RigParts(SerialPortOpener(str(twin.link), settings.baudrate), (("sim-rig", run_twin),),
                    identity=identity, world=twin.driver.firmware.world, clock=clock)


# --- the camera -------------------------------------------------------------------------------


class TwinScene:
    """What the twin's camera sees: a snapshot of the world taken on the event loop.

    The capture thread only ever reads the reference, so it never sees the world half-updated.
    """

    PERIOD_S = 1 / 60

    def __init__(self, world: TwinWorld, period_s: float = PERIOD_S) -> None:
        self._world = world
        self.period_s = period_s
        self.scene = scene_from_shape(world)

    def __call__(self) -> CameraScene:
        return self.scene

    async def run(self) -> None:
        while True:
            self.scene = scene_from_shape(self._world)
            await asyncio.sleep(self.period_s)


def camera_source(settings: Settings, scene: TwinScene | None) -> FrameSource | None:
    """The frame source ``--camera`` names, or ``None`` for ``none``; raises
    :class:`CameraConfigError` for an option that names no usable camera."""
    from cdmsense.camera.realsense_source import RealSenseUnavailable

    option = settings.camera.strip()
    _check_target(option)
    if option.lower() == "sim" and scene is None:
        raise CameraConfigError("--camera sim draws the digital twin, so it needs --rig sim")
    try:
        return source_from_option(option, twin_scene=scene,
                                  renderer=CameraRenderer(whole_cdm_lens(),
                                                          seed=settings.sim_seed))
    except (ValueError, RealSenseUnavailable) as exc:
        raise CameraConfigError(f"--camera {option}: {exc}") from None


def _check_target(option: str) -> None:
    """Refuse what can only be a typing mistake: a path that does not exist."""
    if not option:
        raise CameraConfigError("--camera is empty: use sim, none, a device index or a URL")
    looks_like_path = (
        "://" not in option
        and "!" not in option
        and ("/" in option or "\\" in option or Path(option).suffix != "")
    )
    if looks_like_path and not Path(option).exists():
        raise CameraConfigError(
            f"--camera {option}: no such file, folder or device (expected sim, none,"
            " realsense, a device index, a stream URL, a video file or a folder of images)"
        )


def _camera(settings: Settings, store: Store, rig: RigParts, choices: Choices
            ) -> tuple[CameraService | None, Tasks]:
    if rig.replay is not None:
        if settings.camera.strip().lower() != "none":
            raise CameraConfigError("a --rig replay:FILE brings its own camera (the recorded "
                                    "frames); leave --camera at none")
        replayed = rig.replay.camera_source()
        if replayed is None:
            return None, ()
        camera = CameraService(replayed, store, backoff=choices.camera_backoff)
        return camera, (("camera", camera.run),)
    scene = None if rig.world is None else TwinScene(rig.world)
    source = (camera_source(settings, scene) if choices.camera_source is None
              else choices.camera_source(scene))
    if source is None:
        return None, ()
    camera = CameraService(source, store, backoff=choices.camera_backoff)
    tasks: Tasks = (("camera", camera.run),)
    return camera, ((("twin-scene", scene.run), *tasks) if scene is not None else tasks)


# --- the daemon -------------------------------------------------------------------------------


def build_services(settings: Settings, lock: DataDirLock | None = None,
                   choices: Choices | None = None) -> Services:
    """Choose the hardware from the settings and wire the daemon's parts together.

    The data directory is locked first (or ``lock`` is the lock already taken): nothing here
    touches the directory of another running daemon. :class:`~cdmsense.store.datadir.DataDirBusy`
    says whose it is. The lock is let go by the last closer.
    """
    lock = lock or DataDirLock.acquire(settings.data_dir)
    try:
        return _build(settings, lock, choices or Choices())
    except BaseException:
        lock.release()
        raise


def _build(settings: Settings, lock: DataDirLock, choices: Choices) -> Services:
    rig_parts = choices.rig or _rig_from_settings(settings)
    # One latch for the daemon, kept in the data directory (a restart is not a reset); the rig
    # link asks it before every motion command, whoever sends it.
    estop = EStopLatch(settings.data_dir / STATE_FILENAME)
    rig = RigLink(rig_parts.opener, rig_parts.timing, interlock=estop.refusal)
    store = Store.open(settings.data_dir)
    closers: list[Callable[[], None]] = [store.close, lock.release]
    try:
        if store.interrupted_at_open:
            log.warning("trials %s were unfinished when the daemon last stopped: now "
                        "interrupted, their rows intact; resume them to continue",
                        ", ".join(str(t) for t in store.interrupted_at_open))
        hub = Hub()
        camera, camera_tasks = _camera(settings, store, rig_parts, choices)
        trials = TrialManager(store, rig, hub=hub, camera=camera,
                              config=choices.runner or RunnerConfig.from_settings(settings),
                              clock=rig_parts.clock, identity=rig_parts.identity, estop=estop)
        # The user's models first: one there is used over a shipped one of the same name.
        # What a kill -9 mid-upload or mid-build left (store.leftovers).
        remove_leftovers(settings.data_dir / "models", f"{STAGING_PREFIX}*",
                         "unfinished model upload")
        remove_leftovers(settings.data_dir / "archives", f"{TEMP_PREFIX}*.zip",
                         "half-written archive")
        estimator = Estimator([settings.data_dir / "models", settings.models_dir],
                              active=settings.model, budget_us=settings.model_budget_us,
                              preferred=PREFERRED if camera is not None
                              else PREFERRED_WITHOUT_CAMERA, cpu_clock=True)
        # A history model's state must not continue across a rig reconnect (estimator.state).
        closers.insert(0, rig.add_listener(on_event=lambda e: estimator.on_link_event(e.kind)))
        shape = ShapeStream(rig, mm_per_count=settings.mm_per_count,
                            section_depths_mm=settings.section_depths_mm,
                            stale_after_s=settings.estimate_stale_s, estimator=estimator,
                            camera=camera)
        # The recorder (every trial, and the whole run with --record), the replay's row
        # rebuilder and the Foxglove server each subscribe; none is called by the others.
        recorder = Recorder(
            rig, hub, settings.recordings_dir, mm_per_count=settings.mm_per_count,
            section_depths_mm=settings.section_depths_mm, shape=shape, camera=camera,
            trials=trials, camera_fps=settings.record_camera_fps, record_run=settings.record,
            identity=None if rig_parts.identity is None else rig_parts.identity())
        signals = SignalHistory(rig, mm_per_count=settings.mm_per_count,
                                capacity=settings.signal_history_samples)
        scan = _scan_mode(settings, rig, trials, shape, rig_parts.clock)
        workers: list[tuple[str, BackgroundFactory]] = [
            ("trials", trials.run), ("shape", shape.run), ("recorder", recorder.run),
            ("signals", signals.run), ("scan", lambda: scan.run(estop.subscribe))]
        if rig_parts.replay is not None:
            rows = ReplayRows(rig, store, rig_parts.replay, mm_per_count=settings.mm_per_count,
                              hub=hub)
            workers.append(("replay-rows", rows.run))
        foxglove = _foxglove(settings, shape, hub, camera)
        if foxglove is not None:
            workers.append(("foxglove", foxglove.run))
    except BaseException:
        store.close()
        raise
    services = Services(settings=settings, rig=rig, store=store, estop=estop, trials=trials,
                        estimator=estimator, shape=shape, recorder=recorder, hub=hub,
                        camera=camera, replay=rig_parts.replay, foxglove=foxglove,
                        signals=signals, scan=scan,
                        background=rig_parts.background + camera_tasks,
                        workers=tuple(workers), closers=closers)
    return _with_fleet(settings, services) if settings.nats else services


def _scan_mode(settings: Settings, rig: RigLink, trials: TrialManager,
               shape: ShapeStream, rig_clock: Clock | None) -> ScanMode:
    """The scan mode, with the reading model of the user's models or the shipped one (none:
    the mode says it is unavailable), attached to the shape stream."""
    model: ReadingModel | None = None
    name: str | None = None
    for folder in (settings.data_dir / "models", settings.models_dir):
        path = folder / SCAN_MODEL_FILE
        if path.is_file():
            try:
                model, name = ReadingModel.load(path), path.name
            except (OSError, ValueError, KeyError) as exc:
                log.warning("scan mode: %s is not a reading model (%s)", path, exc)
                continue
            break
    scan = ScanMode(rig, admit=trials.manual, mm_per_count=settings.mm_per_count, model=model,
                    model_name=name, rig_clock=rig_clock)
    shape.scan = scan
    return scan


def _with_fleet(settings: Settings, services: Services) -> Services:
    """The lab (docs/fleet.md), only with --nats: without it nothing of it is even imported.

    The node reads the daemon's public parts (and its status), so it is built from the services
    and joins them as one more worker.
    """
    from cdmsense.fleet.node import build_fleet_node

    node = build_fleet_node(settings, services)
    return dataclasses.replace(services, workers=(*services.workers, ("fleet", node.run)))


def _foxglove(settings: Settings, shape: ShapeStream, hub: Hub,
              camera: CameraService | None) -> FoxgloveBridge | None:
    if settings.foxglove_port is None:
        return None
    from cdmsense.live.foxglove_bridge import FoxgloveBridge

    return FoxgloveBridge(shape, hub, host=settings.foxglove_host, port=settings.foxglove_port,
                          allow_remote=settings.foxglove_allow_remote, camera=camera)
