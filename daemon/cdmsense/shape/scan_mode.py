"""The daemon's ``scan`` mode: motorised racks sweep the sensors along the CDM, again and again,
and :class:`~cdmsense.shape.fusion.ScanFusion` fuses their readings into the whole shape.

Started and stopped by the operator (``POST /api/scan/start``, ``/api/scan/stop``), never by
itself: refused while the e-stop is latched and while a trial or a campaign owns the rig (the
trial manager's admission of a manual command, held for the whole scan, so no trial starts
under it either); it ends on an e-stop (the latch's listener cancels it at once, and every
SLIDE after it is refused by the interlock anyway) and does not come back after a reset. The
tendon is the operator's: a MOVE during a scan changes the bend, and the fusion follows it (the
actuators' steps open the filter's covariance).

Per stop of a sweep: SLIDE both racks to the depth (waiting for DONE), settle, average a few
samples (one reading per stop: repeated samples of one stop share its errors), update the
fusion. The shape stream puts the fused joints on every frame (source ``scan``). Between sweeps
(and between stops) the last fused profile carries the shape: :meth:`ScanMode.joints_mm` is the
seam where a history-aware model may carry it forward instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Literal, Protocol

import numpy as np
from typing_extensions import TypedDict

from cdmsense.bus import Subscription
from cdmsense.clock import Clock, MonotonicClock
from cdmsense.estop import LatchEvent, Listener
from cdmsense.protocol import Sample
from cdmsense.rig.errors import CommandRejected, InterruptCause, MotionInterrupted, RigError
from cdmsense.shape.fusion import ReadingModel, ScanFusion

log = logging.getLogger(__name__)

ScanState = Literal["unavailable", "idle", "scanning", "stopping"]
SCAN_STOPS = 12  # depths per sweep one way
SCAN_MIN_MM = 1.0  # as the scan trials (trials/scan_plan.py) the reading model was fitted on
SCAN_MAX_MM = 86.0
SETTLE_S = 0.3
SAMPLES_PER_STOP = 5
SLIDE_TIMEOUT_S = 30.0
SCAN_MODEL_FILE = "scan-fusion.json"  # the reading model, in a models folder


class ScanRig(Protocol):
    """What the scan needs of the rig link."""

    @property
    def connected(self) -> bool: ...

    @property
    def caps(self) -> frozenset[str]: ...

    def subscribe_samples(self, maxsize: int = 1024) -> Subscription[Sample]: ...

    async def slide(self, side: Literal["L", "R", "B"], target_counts: int, *,
                    wait: bool = True, timeout_s: float = 30.0) -> None: ...


class ScanRefused(Exception):
    """A scan cannot start now (the message says why); ``status`` is the HTTP answer's code."""

    def __init__(self, message: str, status: int = 409) -> None:
        super().__init__(message)
        self.status = status


class ScanStatus(TypedDict):
    state: ScanState
    sweeps_done: int
    stops_done: int
    sweeps_wanted: int | None
    depth_mm: float | None
    ended: str | None  # why the last scan ended
    model: str | None
    readings: int


Admit = Callable[[str], AbstractContextManager[None]]


class ScanMode:
    """One scan at a time; :meth:`start` / :meth:`stop` from the API, :meth:`close` on
    shutdown (cancels and awaits the task)."""

    def __init__(self, rig: ScanRig, *, admit: Admit, mm_per_count: float,
                 model: ReadingModel | None, model_name: str | None = None,
                 max_steps: int = 1440, clock: Callable[[], float] = time.monotonic,
                 rig_clock: Clock | None = None, settle_s: float = SETTLE_S,
                 stops: int = SCAN_STOPS) -> None:
        self.rig = rig
        self.admit = admit
        self.mm_per_count = mm_per_count
        self.model = model
        self.model_name = model_name
        self.max_steps = max_steps
        self.clock = clock  # the shape stream's: when the fused joints were updated
        # The rig's time (a sped-up twin's): settling, sample deadlines and the filter's drift.
        self.rig_clock: Clock = rig_clock or MonotonicClock()
        self.settle_s = settle_s
        self.depths_mm = [SCAN_MIN_MM + (SCAN_MAX_MM - SCAN_MIN_MM) * i / (stops - 1)
                          for i in range(stops)]
        self.fusion = ScanFusion(model, max_steps=max_steps) if model is not None else None
        self._task: asyncio.Task[None] | None = None
        self._stop_requested = False
        self._why = "done"
        self.sweeps_done = 0
        self.stops_done = 0
        self.sweeps_wanted: int | None = None
        self.depth_mm: float | None = None
        self.ended: str | None = None
        self._joints: np.ndarray | None = None
        self._r90: np.ndarray | None = None
        self.updated_at_s: float | None = None

    # --- control --------------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        return self._task is not None and not self._task.done()

    def state(self) -> ScanState:
        if self.fusion is None:
            return "unavailable"
        if not self.active:
            return "idle"
        return "stopping" if self._stop_requested else "scanning"

    def start(self, sweeps: int | None = None) -> ScanStatus:
        """Start sweeping (``sweeps`` down-and-back sweeps, or until stopped); raises
        :class:`ScanRefused`. The admission (e-stop, trials) is taken here and held until the
        scan ends."""
        if self.fusion is None:
            raise ScanRefused("no scan reading model is loaded (models/scan-fusion.json; "
                              "`cdmsense scan-fusion fit`)")
        if self.active:
            raise ScanRefused("a scan is already running; stop it first")
        if not self.rig.connected:
            raise ScanRefused("the rig is not connected", status=503)
        if "slide" not in self.rig.caps:
            raise ScanRefused("a scan needs motorised racks (the firmware's 'slide' capability)")
        admission = self.admit("SLIDE B scan")
        admission.__enter__()  # raises EStopLatched / RigBusy: the API answers 409
        self._stop_requested = False
        self.sweeps_done = self.stops_done = 0
        self.sweeps_wanted = sweeps
        self.ended = None
        self.fusion.reset()
        self._r90 = None
        self._task = asyncio.create_task(self._run(admission), name="scan-mode")
        return self.status()

    def stop(self, why: str = "stopped by the operator") -> ScanStatus:
        """Stop after the slide in progress (the racks stay where it takes them)."""
        if self.active:
            self._stop_requested = True
            self._why = why
        return self.status()

    def abort(self, why: str) -> None:
        """End at once (the e-stop): cancel the task; the rig's STOP has stopped the racks."""
        if self.active and self._task is not None:
            self._why = why
            self._task.cancel()

    async def run(self, subscribe_estop: Callable[[Listener], Callable[[], None]]
                  | None = None) -> None:
        """The daemon's worker: hears the e-stop (any engagement ends a scan at once) until
        cancelled, then ends a scan in progress."""
        def on_latch(event: LatchEvent) -> None:
            if event.kind == "engaged":
                self.abort("the e-stop was pressed")

        unsubscribe = subscribe_estop(on_latch) if subscribe_estop is not None else None
        try:
            await asyncio.Event().wait()
        finally:
            if unsubscribe is not None:
                unsubscribe()
            await self.close()

    async def close(self) -> None:
        task = self._task
        if task is not None and not task.done():
            self._why = "the daemon stopped"
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def status(self) -> ScanStatus:
        return {"state": self.state(), "sweeps_done": self.sweeps_done,
                "stops_done": self.stops_done, "sweeps_wanted": self.sweeps_wanted,
                "depth_mm": None if self.depth_mm is None else round(self.depth_mm, 3),
                "ended": self.ended, "model": self.model_name,
                "readings": 0 if self.fusion is None else self.fusion.filter.readings}

    # --- the fused shape ------------------------------------------------------------------------

    def joints_mm(self) -> np.ndarray | None:
        """The whole shape now ``(5, 2)`` mm: the last fused profile (None before the first
        reading of this scan, or when no scan has run). The seam for 15b: a history-aware
        model may carry the shape between sweeps here instead of the last profile."""
        return self._joints

    def r90_mm(self) -> np.ndarray | None:
        """Each fused joint's calibrated 90 % radius ``(5,)`` mm, from the filter's covariance
        (``ScanFusion.r90_mm``), as of :meth:`joints_mm`; None when the reading model has no
        calibrated intervals."""
        return self._r90

    # --- the sweeps -----------------------------------------------------------------------------

    async def _run(self, admission: AbstractContextManager[None]) -> None:
        self._why = "done"
        try:
            sweep = self.depths_mm + self.depths_mm[-2::-1]
            while not self._stop_requested and (
                    self.sweeps_wanted is None or self.sweeps_done < self.sweeps_wanted):
                for depth in sweep:
                    if self._stop_requested:
                        break
                    await self._stop_at(depth)
                else:
                    self.sweeps_done += 1
            if self._stop_requested:
                self.ended = self._why
            else:
                self.ended = f"{self.sweeps_done} sweeps done"
        except asyncio.CancelledError:
            self.ended = self._why
            raise
        except MotionInterrupted as exc:
            self.ended = f"interrupted: {exc}"
            log.warning("scan: %s", self.ended)
        except CommandRejected as exc:
            self.ended = f"refused: {exc.reason}"
            log.warning("scan: %s", self.ended)
        except RigError as exc:
            self.ended = f"rig error: {exc}"
            log.warning("scan: %s", self.ended)
        finally:
            admission.__exit__(None, None, None)
            log.info("scan ended: %s (%d sweeps, %d stops)", self.ended, self.sweeps_done,
                     self.stops_done)

    async def _stop_at(self, depth_mm: float) -> None:
        await self.rig.slide("B", round(depth_mm / self.mm_per_count), wait=True,
                             timeout_s=SLIDE_TIMEOUT_S)
        self.depth_mm = depth_mm
        await self.rig_clock.sleep(self.settle_s)
        samples = await self._samples(SAMPLES_PER_STOP)
        if not samples:
            return
        assert self.fusion is not None
        rl = float(np.mean([s.rl for s in samples]))
        rr = float(np.mean([s.rr for s in samples]))
        el = float(np.mean([s.el for s in samples])) * self.mm_per_count
        er = float(np.mean([s.er for s in samples])) * self.mm_per_count
        last = samples[-1]
        # The filter's update is tens of µs of numpy; the Jacobian-free joints a few more.
        self.fusion.observe(t_s=self.rig_clock.now(), rl=rl, rr=rr, el_mm=el, er_mm=er, ma=last.ma,
                            mb=last.mb)
        joints = self.fusion.joints_mm()
        if np.all(np.isfinite(joints)):
            self._joints = joints
            # The joints' SDs: 26 small Jacobian columns of numpy, well under a millisecond.
            r90 = self.fusion.r90_mm()
            self._r90 = r90 if r90 is not None and np.all(np.isfinite(r90)) else None
            self.updated_at_s = self.clock()
        self.stops_done += 1

    async def _samples(self, n: int) -> list[Sample]:
        sub = self.rig.subscribe_samples(maxsize=max(8, 2 * n))
        out: list[Sample] = []
        try:
            loop = asyncio.get_running_loop()
            deadline = loop.time() + max(2.0, 0.5 * n)
            while len(out) < n and loop.time() < deadline:
                try:
                    async with asyncio.timeout(1.0):
                        sample = await sub.get()
                except TimeoutError:
                    continue
                if sample.estopped:
                    raise MotionInterrupted(InterruptCause.ESTOP, "the e-stop flag in a sample")
                if not sample.moving and math.isfinite(sample.rl) and math.isfinite(sample.rr):
                    out.append(sample)
        finally:
            sub.close()
        return out

