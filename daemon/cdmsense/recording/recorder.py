"""The recorder: every sample, estimate, event and (at a set rate) camera frame, to MCAP.

One file per trial, always (``<data>/recordings/trial-000007.mcap``, opened when the trial
starts or resumes and finished when it ends), and with ``--record`` one for the daemon's whole
run. On the loop it only takes references and puts them into the writing thread's bounded
queue (:mod:`.files`); its cost per sample is measured and shown in ``/api/status``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cdmsense import __version__
from cdmsense.bus import Hub
from cdmsense.protocol import Sample
from cdmsense.recording.encode import Encoder
from cdmsense.recording.files import CloseFile, FileWriterThread, Item, OpenFile
from cdmsense.shape.frame import ShapeFrame
from cdmsense.shape.ports import SampleSubscription
from cdmsense.trials.recording_files import trial_recording_path

log = logging.getLogger(__name__)

TRIAL_END_STATES = frozenset({"completed", "aborted", "failed", "interrupted"})
COST_WINDOW = 4096


class RecordedRig(Protocol):
    def subscribe_samples(self, maxsize: int = 1024) -> SampleSubscription: ...

    @property
    def hello(self) -> Any: ...


class FrameTap(Protocol):
    """The camera's newest raw image and its sequence number (``CameraService.latest_raw``)."""

    def latest_raw(self) -> tuple[int, NDArray[np.uint8]] | None: ...


class ShapeSinks(Protocol):
    def add_sink(self, sink: Callable[[ShapeFrame], None]) -> Callable[[], None]: ...


class TrialLookup(Protocol):
    def trial(self, trial_id: int) -> Any: ...


class LoopCost:
    """The loop-side cost of recording one item, in a ring of the latest ``COST_WINDOW``."""

    def __init__(self) -> None:
        self._ns = np.zeros(COST_WINDOW, dtype=np.int64)
        self._n = 0

    def add(self, ns: int) -> None:
        self._ns[self._n % COST_WINDOW] = ns
        self._n += 1

    def percentiles_us(self) -> dict[str, float] | None:
        if self._n == 0:
            return None
        data = self._ns[:min(self._n, COST_WINDOW)] / 1000.0
        p50, p99 = np.percentile(data, [50, 99])
        return {"p50_us": round(float(p50), 2), "p99_us": round(float(p99), 2),
                "max_us": round(float(data.max()), 2), "n": int(self._n)}


class Recorder:
    """Run :meth:`run` under the daemon's supervisor (a worker: it stops before the rig)."""

    def __init__(
        self,
        rig: RecordedRig,
        hub: Hub,
        directory: Path,
        *,
        mm_per_count: float,
        section_depths_mm: Sequence[float] = (),
        shape: ShapeSinks | None = None,
        camera: FrameTap | None = None,
        trials: TrialLookup | None = None,
        camera_fps: float = 5.0,
        record_run: bool = False,
        identity: dict[str, Any] | None = None,
        flush_interval_s: float = 1.0,
    ) -> None:
        self.rig = rig
        self.hub = hub
        self.directory = directory
        self.shape = shape
        self.camera = camera
        self.trials = trials
        self.camera_fps = camera_fps
        self.record_run = record_run
        self.identity = dict(identity or {})
        self.identity.update(mm_per_count=mm_per_count,
                             section_depths_mm=list(section_depths_mm))
        self.writer = FileWriterThread(Encoder(mm_per_count), flush_interval_s=flush_interval_s)
        self.sample_cost = LoopCost()
        self.frame_cost = LoopCost()
        self.run_path: Path | None = None
        self.samples = 0
        self.images = 0

    # --- lifetime -----------------------------------------------------------------------------

    async def run(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        self.writer.start()
        if self.record_run:
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
            self.run_path = self.directory / f"run-{stamp}.mcap"
            self.writer.control(OpenFile("run", self.run_path, self._metadata(kind="run")))
        remove_sink = None
        if self.shape is not None:
            remove_sink = self.shape.add_sink(self._on_frame)
        try:
            async with asyncio.TaskGroup() as tasks:
                tasks.create_task(self._samples(), name="recorder-samples")
                tasks.create_task(self._events(), name="recorder-events")
                if self.camera is not None and self.camera_fps > 0:
                    tasks.create_task(self._images(self.camera), name="recorder-camera")
        finally:
            if remove_sink is not None:
                remove_sink()
            # Finishing files (footer, summary) is file I/O: off the loop, bounded in time.
            await asyncio.shield(asyncio.to_thread(self.writer.stop))

    def trial_path(self, trial_id: int) -> Path:
        return trial_recording_path(self.directory, trial_id)

    def status(self) -> dict[str, Any]:
        return {
            "directory": str(self.directory),
            "open": {k: str(v) for k, v in self.writer.open_paths.items()},
            "run_file": None if self.run_path is None else str(self.run_path),
            "samples": self.samples, "images": self.images,
            "written": self.writer.written, "dropped": self.writer.dropped,
            "errors": self.writer.errors, "queued": self.writer.pending,
            "files_failed": self.writer.failed, "last_error": self.writer.last_error,
            "rows_unmatched": self.writer.encoder.rows_unmatched,
            "loop_cost_per_sample": self.sample_cost.percentiles_us(),
            "loop_cost_per_estimate": self.frame_cost.percentiles_us(),
        }

    # --- the loop side ------------------------------------------------------------------------

    async def _samples(self) -> None:
        sub = self.rig.subscribe_samples(maxsize=8192)
        try:
            while True:
                sample = await sub.get()
                self._on_sample(sample)
        finally:
            sub.close()

    def _on_sample(self, sample: Sample) -> None:
        t0 = time.perf_counter_ns()
        self.writer.put(Item("sample", time.time_ns(), sample))
        self.samples += 1
        self.sample_cost.add(time.perf_counter_ns() - t0)

    def _on_frame(self, frame: ShapeFrame) -> None:
        t0 = time.perf_counter_ns()
        self.writer.put(Item("estimate", time.time_ns(), frame.wire))
        self.frame_cost.add(time.perf_counter_ns() - t0)

    async def _events(self) -> None:
        with self.hub.subscribe(maxsize=1024) as events:
            async for event in events:
                self._on_event(event)

    def _on_event(self, event: dict[str, Any]) -> None:
        # A trial's file opens before its "running" event and closes after its end.
        is_state = event.get("topic") == "trial.state"
        if is_state and event.get("state") == "running":
            self._trial_state(event)
        self.writer.put(Item("event", time.time_ns(), event))
        if is_state and event.get("state") != "running":
            self._trial_state(event)

    def _trial_state(self, event: dict[str, Any]) -> None:
        trial_id = event.get("trial_id")
        if not isinstance(trial_id, int):
            return
        key = f"trial-{trial_id}"
        state = event.get("state")
        if state == "running" and key not in self.writer.open_paths:
            # A resumed trial's file already holds its earlier part: carried over, not lost.
            self.writer.control(OpenFile(key, self.trial_path(trial_id),
                                         self._metadata(kind="trial", trial_id=trial_id),
                                         carry_over=True))
            self.writer.open_paths[key] = self.trial_path(trial_id)
        elif state in TRIAL_END_STATES:
            self.writer.control(CloseFile(key))

    async def _images(self, camera: FrameTap) -> None:
        period = 1.0 / self.camera_fps
        last_seq = -1
        while True:
            await asyncio.sleep(period)
            newest = camera.latest_raw()
            if newest is None or newest[0] == last_seq:
                continue
            last_seq = newest[0]
            if self.writer.put(Item("image", time.time_ns(), newest[1])):
                self.images += 1

    def _metadata(self, **extra: Any) -> dict[str, Any]:
        meta: dict[str, Any] = {"software": f"cdmsense {__version__}", **self.identity, **extra}
        hello = self.rig.hello
        if hello is not None:
            meta["hello"] = {"name": hello.name, "fw_version": hello.fw_version,
                             "protocol": hello.protocol, "caps": list(hello.caps)}
        trial_id = extra.get("trial_id")
        if self.trials is not None and isinstance(trial_id, int):
            try:
                record = self.trials.trial(trial_id)
            except LookupError:
                record = None
            if record is not None:
                meta["trial"] = {"id": record.id, "spec": record.spec, "section": record.section,
                                 "direction": record.direction, "label": record.label,
                                 "total_rows": record.total_rows,
                                 "campaign_id": record.campaign_id}
        return meta
