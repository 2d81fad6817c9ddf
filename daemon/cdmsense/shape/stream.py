"""The shape stream: every rig sample becomes a shape frame, fanned out to any number of clients.

:class:`ShapeStream` consumes the rig's samples, asks the estimator for the joint at the sensors'
section (or all five, with a full-shape model), keeps the latest estimate per joint, reads the
camera's newest observation as ground truth, builds the smooth curve and publishes one
:class:`~cdmsense.shape.frame.ShapeFrame` per sample on a :class:`~cdmsense.bus.Broadcast`.
``joints`` are the estimator's only; the camera's joints are ground truth and go in ``truth``,
never in ``joints``. An estimate older than ``stale_after_s`` (default 2 s) stays in ``joints``
marked ``stale`` with its age, and leaves the curve. Without a model (or away from a section,
where the paper's network has no answer) there is no estimate: ``joints`` is empty and
``model_state`` says why; frames still flow so the dashboard's traces stay live. A depth model
(the estimator's ``any_depth``: the depth is one of its inputs) is asked at every depth.

Inference runs on the event loop while it is cheap: a thread hop costs about as much as a small
model's whole call (measured in ``tests/unit/shape/test_stream.py``'s benchmark note and
``docs/dashboard.md``). When the measured call time stays above ``thread_above_us`` the stream
moves inference to one worker thread (onnxruntime releases the GIL), and back when it is cheap.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from typing_extensions import TypedDict

from cdmsense.bus import Broadcast, Subscription
from cdmsense.protocol import Sample
from cdmsense.shape.curve import shape_curve
from cdmsense.shape.estimates import JointBoard, section_at, usable_joints, usable_radii
from cdmsense.shape.frame import CameraState, ModelState, ShapeFrame, WireFrame, WireJoint
from cdmsense.shape.ports import (
    JointEstimator,
    MarkerTruth,
    Prediction,
    SampleSource,
    TruthCamera,
)

if TYPE_CHECKING:
    from cdmsense.shape.scan_mode import ScanStatus

log = logging.getLogger(__name__)

SECTION_TOLERANCE_MM = 3.0  # how far from a section's depth the sensors may be for an estimate

TRUTH_STALE_S = 1.0
DEFAULT_STALE_AFTER_S = 2.0  # an estimate older than this leaves the curve
DEFAULT_IDLE_AFTER_S = 1.0  # no estimator call for this long: the model is idle
_EWMA = 0.1


class ScanFeed(Protocol):
    """What the stream reads of a scan: is it running, its fused joints and their time."""

    @property
    def active(self) -> bool: ...

    @property
    def updated_at_s(self) -> float | None: ...

    def joints_mm(self) -> np.ndarray | None:
        """The fused shape, ``(5, 2)`` mm, joint 1 first; None before a reading."""
        ...

    def r90_mm(self) -> np.ndarray | None:
        """Each fused joint's calibrated 90 % radius ``(5,)`` mm; None without a calibration."""
        ...

    def status(self) -> ScanStatus: ...


class ShapeStreamStatus(TypedDict):
    """The stream's counters (``GET /api/shape``, ``/api/status``)."""

    frames: int
    clients: int
    samples_dropped: int
    model: bool | None
    model_state: ModelState
    model_error: str | None
    infer_calls: int
    last_infer_age_s: float | None
    stale_after_s: float
    camera: bool
    infer_us_mean: float | None
    build_us_mean: float | None
    infer_in_thread: bool
    latest_seq: int | None


class ShapeStream:
    """Samples in, shape frames out. Run :meth:`run` under the daemon's supervisor."""

    def __init__(
        self,
        rig: SampleSource,
        *,
        mm_per_count: float,
        section_depths_mm: Sequence[float],
        estimator: JointEstimator | None = None,
        camera: TruthCamera | None = None,
        sample_queue: int = 256,
        thread_above_us: float = 400.0,
        clock: Callable[[], float] = time.monotonic,
        stale_after_s: float = DEFAULT_STALE_AFTER_S,
        idle_after_s: float = DEFAULT_IDLE_AFTER_S,
    ) -> None:
        if stale_after_s <= 0 or idle_after_s <= 0:
            raise ValueError("stale_after_s and idle_after_s must be positive (s)")
        self.stale_after_s = stale_after_s
        self.idle_after_s = idle_after_s
        self.infer_calls = 0
        self.model_error: str | None = None
        self._last_infer_s: float | None = None
        self.rig = rig
        self.estimator = estimator
        self.camera = camera
        self.mm_per_count = mm_per_count
        self.section_depths_mm = tuple(section_depths_mm)
        self.sample_queue = sample_queue
        self.thread_above_us = thread_above_us
        self.clock = clock
        self.frames: Broadcast[ShapeFrame] = Broadcast()
        self.latest: ShapeFrame | None = None
        self.board = JointBoard()
        self.frames_built = 0
        self.samples_dropped = 0
        self.infer_us_mean: float | None = None
        self.build_us_mean: float | None = None
        self.infer_in_thread = False
        self.model_ok: bool | None = None
        self._camera_seq: int | None = None
        self._camera_seen_s = 0.0
        self._truth: list[list[float]] | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._sub: Subscription[Sample] | None = None
        self._sinks: list[Callable[[ShapeFrame], None]] = []
        # The scan mode (issue 15), attached by the composition root when the rig can scan.
        self.scan: ScanFeed | None = None

    # --- clients ------------------------------------------------------------------------------

    def subscribe(self, maxsize: int = 2) -> Subscription[ShapeFrame]:
        """A client's queue: the newest ``maxsize`` frames win, older ones are skipped."""
        return self.frames.subscribe(maxsize)

    def add_sink(self, sink: Callable[[ShapeFrame], None]) -> Callable[[], None]:
        """Call ``sink(frame)`` on the loop as each frame is published (it must not block: a
        WebSocket client writes it to its socket or into its own bounded queue); returns the
        function that removes it, for ``finally``."""
        self._sinks.append(sink)

        def remove() -> None:
            if sink in self._sinks:
                self._sinks.remove(sink)

        return remove

    @property
    def client_count(self) -> int:
        return self.frames.subscriber_count + len(self._sinks)

    def status(self) -> ShapeStreamStatus:
        return {
            "frames": self.frames_built,
            "clients": self.client_count,
            "samples_dropped": self.samples_dropped + (self._sub.dropped if self._sub else 0),
            "model": self.model_ok,
            "model_state": self.model_state(self.clock()),
            "model_error": self.model_error,
            "infer_calls": self.infer_calls,
            "last_infer_age_s": None if self._last_infer_s is None
            else round(self.clock() - self._last_infer_s, 3),
            "stale_after_s": self.stale_after_s,
            "camera": self.camera is not None,
            "infer_us_mean": _r(self.infer_us_mean),
            "build_us_mean": _r(self.build_us_mean),
            "infer_in_thread": self.infer_in_thread,
            "latest_seq": None if self.latest is None else self.latest.seq,
        }

    def model_state(self, now: float) -> ModelState:
        """``none``, ``unavailable``, ``idle`` (not asked lately) or ``answering``."""
        if self.estimator is None:
            return "none"
        if self.model_ok is False:
            return "unavailable"
        last = self._last_infer_s
        if last is None or now - last > self.idle_after_s:
            return "idle"
        return "answering"

    # --- the loop -----------------------------------------------------------------------------

    async def run(self) -> None:
        """Build and publish a frame per sample until cancelled."""
        sub = self.rig.subscribe_samples(maxsize=self.sample_queue)
        self._sub = sub if isinstance(sub, Subscription) else None
        try:
            while True:
                sample = await sub.get()
                received = time.perf_counter()
                try:
                    await self._handle(sample, received)
                    if self.client_count:
                        # Samples come in bursts (several lines per read): let every client's
                        # sender take this frame before the next one replaces it in its queue.
                        await asyncio.sleep(0)
                except asyncio.CancelledError:
                    raise
                except Exception:  # one bad sample must not end the stream
                    log.exception("shape stream: could not build the frame of sample %d",
                                  sample.seq)
        finally:
            if self._sub is not None:
                self.samples_dropped += self._sub.dropped
                self._sub = None
            sub.close()
            if self._executor is not None:
                self._executor.shutdown(wait=False, cancel_futures=True)
                self._executor = None

    async def _handle(self, sample: Sample, received: float) -> None:
        el_mm = sample.el * self.mm_per_count
        er_mm = sample.er * self.mm_per_count
        depth_mm = (el_mm + er_mm) / 2.0  # bending moves E_L and E_R oppositely: the mean is depth
        section = section_at(depth_mm, self.section_depths_mm)
        # The network only knows the sensors at a section; between sections it has no answer
        # (a depth model, which takes the depth as an input, answers at every depth).
        at_section = abs(depth_mm - self.section_depths_mm[section - 1]) <= SECTION_TOLERANCE_MM
        any_depth = self.estimator is not None and self.estimator.any_depth
        infer_us = 0.0
        scan = self.scan
        if scan is not None and scan.active:
            # A scan carries the whole shape: its fused joints, not the section's one.
            self._put_scan(scan)
        elif self.estimator is not None and (at_section or any_depth):
            infer_us = await self._infer(sample, el_mm, er_mm, section, depth_mm)
        frame = self.build(sample, el_mm, er_mm, section, infer_us, received,
                           at_section=at_section)
        if scan is not None and scan.active:
            frame = self._with_scan(frame, scan)
        self.publish(frame)

    def _put_scan(self, scan: ScanFeed) -> None:
        joints = scan.joints_mm()
        at = scan.updated_at_s
        if joints is None or at is None:
            return
        arcs = dict(zip(range(1, 6), self.section_depths_mm, strict=False))
        # The fused joints' 90 % radii (the filter's covariance, calibrated), when it has them.
        r90 = scan.r90_mm()
        r90_mm = (None if r90 is None else
                  usable_radii(dict(enumerate(r90.reshape(-1)[:5].tolist(), start=1))))
        self.board.update("scan", {n: (float(x), float(y)) for n, (x, y) in
                                   enumerate(joints.tolist(), start=1)}, at, arcs, r90_mm)

    @staticmethod
    def _with_scan(frame: ShapeFrame, scan: ScanFeed) -> ShapeFrame:
        status = scan.status()
        wire = frame.wire
        wire["scan"] = {"state": status["state"], "sweeps": status["sweeps_done"],
                        "depth_mm": status["depth_mm"]}
        return ShapeFrame.of(wire)

    async def _infer(self, sample: Sample, el_mm: float, er_mm: float, section: int,
                     depth_mm: float | None = None) -> float:
        estimator = self.estimator
        assert estimator is not None
        args = (sample.rl, sample.rr, el_mm, er_mm, section)
        try:
            # A history-aware model is told each fed sample's seq (it resets on a gap).
            estimator.note_seq(sample.seq)
            if self.infer_in_thread:
                if self._executor is None:
                    self._executor = ThreadPoolExecutor(1, thread_name_prefix="shape-infer")
                loop = asyncio.get_running_loop()
                result, call_us = await loop.run_in_executor(self._executor, _timed,
                                                             estimator.predict, args)
            else:
                result, call_us = _timed(estimator.predict, args)
            joints = usable_joints(result.joints_mm)
            radii = usable_radii(result.r90_mm)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            if self.model_ok is not False:
                log.warning("shape stream: no model estimate (%s); no joint estimates until "
                            "the estimator answers", exc)
            self.model_ok = False
            self.model_error = str(exc) or type(exc).__name__
            self.board.clear()
            return 0.0
        if self.model_ok is not True:
            log.info("shape stream: estimator answering")
        self.model_ok = True
        self.model_error = None
        now = self.clock()
        self.infer_calls += 1
        self._last_infer_s = now
        # Label each estimate by its arc length along the CDM: a one-joint network estimates
        # the body where the sensor tips are (the depth), not the section's marker.
        arcs = {n: (depth_mm if len(joints) == 1 and depth_mm is not None
                    else self.section_depths_mm[n - 1]) for n in joints}
        self.board.update("model", joints, now, arcs, radii)
        self._choose_thread(call_us)
        return result.latency_us  # the estimator's own measure of its call

    def _choose_thread(self, call_us: float) -> None:
        mean = self.infer_us_mean = call_us if self.infer_us_mean is None else (
            (1 - _EWMA) * self.infer_us_mean + _EWMA * call_us)
        if not self.infer_in_thread and mean > self.thread_above_us:
            self.infer_in_thread = True
            log.info("shape stream: inference takes %.0f µs; moving it to a worker thread", mean)
        elif self.infer_in_thread and mean < self.thread_above_us / 2:
            self.infer_in_thread = False
            log.info("shape stream: inference takes %.0f µs; back on the event loop", mean)

    # --- frames -------------------------------------------------------------------------------

    def build(self, sample: Sample, el_mm: float, er_mm: float, section: int, infer_us: float,
              received: float, *, at_section: bool = True) -> ShapeFrame:
        """The frame of one sample, from the board and the camera (no I/O)."""
        now = self.clock()
        self._read_camera(now)
        estimates = self.board.current()
        joints: list[WireJoint] = []
        current: list[tuple[float, float]] = []
        for e in estimates:
            age_s = now - e.at_s
            stale = age_s > self.stale_after_s
            joint: WireJoint = {"n": e.n, "x": round(e.x_mm, 3), "y": round(e.y_mm, 3),
                                "age_ms": round(age_s * 1e3, 1), "source": e.source,
                                "stale": stale}
            if e.s_mm is not None:
                joint["s_mm"] = round(e.s_mm, 2)
            if e.r90_mm is not None:
                joint["r90_mm"] = round(e.r90_mm, 3)
            joints.append(joint)
            if not stale:
                current.append((e.x_mm, e.y_mm))
        curve, tip_deg = shape_curve(current)
        truth_live = now - self._camera_seen_s <= TRUTH_STALE_S
        truth = self._truth if truth_live else None
        camera: CameraState = "none" if self.camera is None else (
            "live" if truth_live and self._truth is not None else "stale")
        wire: WireFrame = {
            "type": "shape",
            "seq": sample.seq,
            "t": time.time(),
            "joints": joints,
            "curve": curve,
            "tip_deg": round(tip_deg, 2),
            "truth": truth,
            "latency_us": {"infer": round(infer_us, 1), "total": 0.0},
            "section": section,
            "model": bool(self.model_ok),
            "model_state": self.model_state(now),
            "at_section": at_section,
            "stale_after_ms": round(self.stale_after_s * 1e3, 1),
            "camera": camera,
            "sample": {"t_ms": sample.t_ms, "rl": sample.rl, "rr": sample.rr,
                       "el_mm": round(el_mm, 3), "er_mm": round(er_mm, 3), "ma": sample.ma,
                       "mb": sample.mb, "flags": sample.flags},
        }
        total_us = (time.perf_counter() - received) * 1e6
        wire["latency_us"]["total"] = round(total_us, 1)
        self.build_us_mean = total_us if self.build_us_mean is None else (
            (1 - _EWMA) * self.build_us_mean + _EWMA * total_us)
        return ShapeFrame.of(wire)

    def publish(self, frame: ShapeFrame) -> None:
        self.latest = frame
        self.frames_built += 1
        self.frames.publish(frame)
        for sink in tuple(self._sinks):
            try:
                sink(frame)
            except Exception:  # one client's fault must not stop the others' frames
                log.exception("shape stream: a frame sink failed")

    def _read_camera(self, now: float) -> None:
        if self.camera is None:
            return
        try:
            obs: MarkerTruth | None = self.camera.latest
        except Exception as exc:  # a camera fault must not stop the shape
            log.debug("shape stream: camera unreadable: %s", exc)
            return
        if obs is None or obs.frame_seq == self._camera_seq:
            return
        self._camera_seq = obs.frame_seq
        if obs.joints_mm is None:
            return  # a flagged frame: keep the last good truth, ageing
        arr = np.asarray(obs.joints_mm, dtype=np.float64).reshape(-1, 2)
        self._camera_seen_s = now
        self._truth = np.round(arr, 3).tolist()


def _timed(fn: Callable[..., Prediction], args: tuple[Any, ...]) -> tuple[Prediction, float]:
    t0 = time.perf_counter()
    result = fn(*args)
    return result, (time.perf_counter() - t0) * 1e6


def _r(value: float | None) -> float | None:
    return None if value is None else round(value, 1)
