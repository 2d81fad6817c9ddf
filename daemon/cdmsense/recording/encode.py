"""What the recorder's thread turns loop items into: (topic, JSON bytes) messages.

The loop hands over references (a decoded sample, a shape frame's wire dict, a camera image,
an event); everything costly (JSON, JPEG, base64, the scene) happens here, off the loop.
"""

from __future__ import annotations

import base64
import itertools
import json
import math
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cdmsense.protocol import Sample
from cdmsense.recording import scene
from cdmsense.recording import topics as tp
from cdmsense.trials.averaging import average_samples

ROW_WINDOW_SAMPLES = 2048  # samples kept to find the ones a row averaged
ROW_WAIT_NS = 2_000_000_000  # how long a row waits for its last samples to reach the thread


def dumps(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def sample_dict(s: Sample) -> dict[str, Any]:
    return {"seq": s.seq, "t_ms": s.t_ms, "rl": s.rl, "rr": s.rr, "el": s.el, "er": s.er,
            "ma": s.ma, "mb": s.mb, "flags": s.flags}


@dataclass(frozen=True, slots=True)
class Encoded:
    topic: str
    log_ns: int
    data: bytes


@dataclass(slots=True)
class _PendingRow:
    log_ns: int
    payload: dict[str, Any]


class Encoder:
    """Stateful: it remembers recent samples (to name the ones each trial row averaged) and
    when it last drew the scene (the 3D scene and transforms go at most ``scene_hz``)."""

    def __init__(self, mm_per_count: float, *, scene_hz: float = 30.0, jpeg_quality: int = 85
                 ) -> None:
        self.mm_per_count = mm_per_count
        self.scene_period_ns = 0 if scene_hz <= 0 else int(1e9 / scene_hz)
        self.jpeg_quality = jpeg_quality
        self._recent: deque[Sample] = deque(maxlen=ROW_WINDOW_SAMPLES)
        self._pending: list[_PendingRow] = []
        self._last_scene_ns = -(1 << 62)
        self.rows_unmatched = 0

    # --- per kind -----------------------------------------------------------------------------

    def sample(self, log_ns: int, s: Sample) -> Iterator[Encoded]:
        d = sample_dict(s)
        yield Encoded(tp.SAMPLE, log_ns, dumps(d))
        yield Encoded(tp.SIGNALS, log_ns, dumps(scene.signals(d, self.mm_per_count)))
        self._recent.append(s)
        if self._pending:
            yield from self.rows(log_ns, force=False)

    def estimate(self, log_ns: int, wire: Mapping[str, Any]) -> Iterator[Encoded]:
        yield Encoded(tp.ESTIMATE, log_ns, dumps(wire))
        if log_ns - self._last_scene_ns >= self.scene_period_ns:
            self._last_scene_ns = log_ns
            yield Encoded(tp.SHAPE, log_ns, dumps(scene.scene_update(wire, log_ns)))
            yield Encoded(tp.TF, log_ns, dumps(scene.frame_transforms(wire, log_ns)))

    def image(self, log_ns: int, image: NDArray[np.uint8]) -> Iterator[Encoded]:
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            return
        yield Encoded(tp.IMAGE, log_ns, dumps({
            "timestamp": scene.stamp(log_ns), "frame_id": "camera", "format": "jpeg",
            "data": base64.b64encode(jpeg.tobytes()).decode()}))

    def event(self, log_ns: int, event: Mapping[str, Any]) -> Iterator[Encoded]:
        yield Encoded(tp.EVENTS, log_ns, dumps(_finite(event)))
        if event.get("topic") == "trial.row":
            self._pending.append(_PendingRow(log_ns, dict(event)))
            yield from self.rows(log_ns, force=False)

    # --- trial rows ---------------------------------------------------------------------------

    def rows(self, now_ns: int, *, force: bool) -> Iterator[Encoded]:
        """Rows whose samples have all arrived (or, with ``force`` or after a wait, as they
        are): each with the seqs of the first and last sample it averaged."""
        keep: list[_PendingRow] = []
        for pending in self._pending:
            row = pending.payload.get("row") or {}
            window = self._window_of(row)
            if window is None and not force and now_ns - pending.log_ns < ROW_WAIT_NS:
                keep.append(pending)
                continue
            if window is None:
                self.rows_unmatched += 1
            yield Encoded(tp.TRIAL_ROW, pending.log_ns, dumps(_finite({
                "trial_id": pending.payload.get("trial_id"), "index": row.get("index"),
                "sample_seqs": window, "row": row})))
        self._pending = keep

    def _window_of(self, row: Mapping[str, Any]) -> list[int] | None:
        """The run of consecutive samples whose average is exactly the row's (the runner
        averages ``n_samples`` consecutive samples with the same function)."""
        n = row.get("n_samples")
        if not isinstance(n, int) or n < 1 or len(self._recent) < n:
            return None
        recent = list(self._recent)
        want = (row.get("R_L"), row.get("R_R"), row.get("E_L"), row.get("E_R"))
        # The spreads too: with the rig still, a later window often has the same means (the
        # ADC's few levels) but other samples; matching it would replay another row.
        want_sd = tuple(row.get(k, _UNSET) for k in ("R_L_sd", "R_R_sd", "E_L_sd", "E_R_sd"))
        for end in range(len(recent), n - 1, -1):
            window = recent[end - n:end]
            if any((b.seq - a.seq) % 2**32 != 1 for a, b in itertools.pairwise(window)):
                continue
            avg = average_samples(window, self.mm_per_count)
            if (avg.r_l, avg.r_r, avg.e_l_mm, avg.e_r_mm) == want and all(
                    w is _UNSET or _same(w, got) for w, got in zip(
                        want_sd, (avg.r_l_sd, avg.r_r_sd, avg.e_l_sd_mm, avg.e_r_sd_mm),
                        strict=True)):
                return [window[0].seq, window[-1].seq]
        return None


_UNSET = object()  # a row without the key (an older payload): not compared


def _same(recorded: Any, value: float) -> bool:
    """A row's spread (null for NaN, as the row's JSON carries it) against a window's."""
    if recorded is None:
        return math.isnan(value)
    return bool(recorded == value)


def _finite(value: Any) -> Any:
    """JSON cannot carry NaN: it becomes null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
