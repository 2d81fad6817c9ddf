"""The service: the daemon's parts in one place, and the supervisor that runs their tasks.

:mod:`cdmsense.compose` builds it from settings (choosing the hardware); the API only sees it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from pydantic import BaseModel, Field

from cdmsense import __version__
from cdmsense.bus import Hub
from cdmsense.camera_service import CameraService
from cdmsense.config import Settings
from cdmsense.estimator import Estimator
from cdmsense.estop import EStopLatch, LatchEvent
from cdmsense.recording import Recorder
from cdmsense.recording.replay import ReplaySession
from cdmsense.rig.errors import RigError
from cdmsense.rig.link import LinkEvent, RigLink
from cdmsense.shape import ShapeStream
from cdmsense.shape.scan_mode import ScanMode
from cdmsense.shape.stream import ShapeStreamStatus
from cdmsense.signals import SignalHistory
from cdmsense.store import Store
from cdmsense.trials import TrialManager
from cdmsense.trials.manager import QueueCounts
from cdmsense.trials.views import TrialView

if TYPE_CHECKING:  # the foxglove extra: imported only where the settings ask for it
    from cdmsense.live.foxglove_bridge import FoxgloveBridge

log = logging.getLogger(__name__)

SHUTDOWN_TIMEOUT_S = 5.0  # each group of tasks (the devices; the workers get more, below)
# The workers include the recorder, which finishes its MCAP files in a thread for up to 10 s
# (recording/files.py): their bound covers that, and the whole shutdown's covers both groups,
# so a slow disk ends the files instead of leaving the devices running behind a timeout.
WORKERS_STOP_S = 12.0
WHOLE_SHUTDOWN_S = WORKERS_STOP_S + SHUTDOWN_TIMEOUT_S + 3.0

BackgroundFactory = Callable[[], Coroutine[object, object, None]]


JsonObject = dict[str, Any]


class ClientCounts(BaseModel):
    """WebSocket clients of the API (the daemon's own subscribers are not clients)."""

    events: int = Field(description="connected /ws/events clients")
    shape: int = Field(description="connected /ws/shape clients")


class DaemonStatus(BaseModel):
    """``GET /api/status``: every part of the daemon at a glance."""

    version: str
    estop: JsonObject = Field(description="the e-stop latch (engaged, by what, since when)")
    rig: JsonObject = Field(description="rig link: connection, HELLO, counters, latest sample")
    camera: JsonObject | None = Field(description="null without a camera")
    model: JsonObject = Field(description="the estimator: active model, latency (µs), budget")
    trial: TrialView | None = Field(description="the running trial (null when idle)")
    queue: QueueCounts
    shape: ShapeStreamStatus
    recording: JsonObject = Field(description="the MCAP recorder")
    replay: JsonObject | None = Field(description="the replayed recording (null when live)")
    foxglove: JsonObject | None = Field(description="the Foxglove server (null when off)")
    tasks: int = Field(description="asyncio tasks on the daemon's loop")
    clients: ClientCounts | None = Field(
        description="the API's WebSocket clients (null in the lab's cmd.status: not counted there)")


class Background(Protocol):
    """Something the supervisor runs for the daemon's lifetime (the twin, the camera, ...)."""

    async def run(self) -> None: ...


@dataclass(frozen=True, eq=False)
class Services:
    """The daemon's parts, built once by :func:`cdmsense.compose.build_services` and not
    changed after; the supervisor (:meth:`run`) runs their tasks."""

    settings: Settings
    rig: RigLink
    store: Store
    estop: EStopLatch
    trials: TrialManager
    estimator: Estimator
    shape: ShapeStream
    recorder: Recorder
    hub: Hub
    camera: CameraService | None = None
    replay: ReplaySession | None = None
    foxglove: FoxgloveBridge | None = None
    signals: SignalHistory | None = None
    scan: ScanMode | None = None  # the scan mode (issue 15): sweeps and scan fusion
    background: tuple[tuple[str, BackgroundFactory], ...] = ()
    workers: tuple[tuple[str, BackgroundFactory], ...] = ()
    closers: list[Callable[[], None]] = field(default_factory=list)
    started: asyncio.Event = field(default_factory=asyncio.Event)
    version: str = __version__

    async def run(self) -> None:
        """Run every task until cancelled, or until one of them fails.

        Devices (``background``: the twin, the rig link, the camera) start first and stop last;
        ``workers`` (trials, the shape stream, ...) start after them and stop first, so a
        running trial can still bring its actuators back to 0 while the link is up.
        """
        devices = [asyncio.create_task(factory(), name=name) for name, factory in self.background]
        devices.append(asyncio.create_task(self.rig.run(), name="rig-link"))
        workers = [asyncio.create_task(factory(), name=name) for name, factory in self.workers]
        workers.append(asyncio.create_task(self._configure_rig_on_connect(), name="rig-config"))
        unsubscribe = self.estop.subscribe(self._publish_estop)
        self.started.set()
        try:
            done, _ = await asyncio.wait([*devices, *workers],
                                         return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                if not task.cancelled() and task.exception() is not None:
                    log.error("task %s failed; stopping the daemon", task.get_name(),
                              exc_info=task.exception())
                    raise task.exception()  # type: ignore[misc]
                log.error("task %s ended unexpectedly; stopping the daemon", task.get_name())
            raise RuntimeError(f"tasks ended: {', '.join(t.get_name() for t in done)}")
        finally:
            self.started.clear()
            unsubscribe()
            await _cancel_and_wait(workers, "daemon stopping: workers first", WORKERS_STOP_S)
            await _cancel_and_wait(devices, "daemon stopping: devices last", SHUTDOWN_TIMEOUT_S)
            self.close()

    def close(self) -> None:
        """Run the closers, once, in order (the data directory's lock is the last of them)."""
        closers = list(self.closers)
        self.closers.clear()
        for close in closers:
            close()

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

    def _publish_estop(self, event: LatchEvent) -> None:
        self.hub.publish("estop", {"event": event.kind, **event.status})

    def status(self, clients: ClientCounts | None) -> DaemonStatus:
        """Everything ``GET /api/status`` shows; ``clients`` are the API's (the daemon's own
        subscribers, the recorder, the Foxglove bridge and the lab's node, are not clients;
        ``None`` where nobody counts them)."""
        return DaemonStatus(
            version=self.version,
            estop=self.estop.status(),
            rig=self.rig.status(),
            camera=None if self.camera is None else self.camera.status(),
            model=self.estimator.status(),
            trial=self.trials.status(),
            queue=self.trials.queue_counts(),
            shape=self.shape.status(),
            recording=self.recorder.status(),
            replay=None if self.replay is None else self.replay.status(),
            foxglove=None if self.foxglove is None else self.foxglove.status(),
            tasks=len(asyncio.all_tasks()),
            clients=clients,
        )


async def _cancel_and_wait(tasks: list[asyncio.Task[None]], why: str, timeout_s: float) -> None:
    """Cancel tasks we own and wait for them (bounded); their errors are logged, not raised."""
    for task in tasks:
        task.cancel(why)
    if not tasks:
        return
    _, pending = await asyncio.wait(tasks, timeout=timeout_s)
    for task in pending:
        log.error("task %s did not stop within %.0f s", task.get_name(), timeout_s)
    for task in tasks:
        if task.done() and not task.cancelled() and task.exception() is not None:
            log.error("task %s failed while stopping", task.get_name(),
                      exc_info=task.exception())


def _event_payload(event: LinkEvent) -> dict[str, Any]:
    return {"kind": event.kind, "detail": event.detail, "t": event.t}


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
            async with asyncio.timeout(WHOLE_SHUTDOWN_S):
                await task
        except TimeoutError:
            log.error("tasks did not stop within %.0f s", WHOLE_SHUTDOWN_S)
