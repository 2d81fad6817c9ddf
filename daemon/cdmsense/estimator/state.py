"""History-aware (stateful) models: an ONNX graph with its state as explicit input and output.

A history model's graph takes ``rfs_encoders`` (``[1, 4]``, as every model) and ``state_in``
(``[1, S]``) and gives ``joints_mm`` and ``state_out`` (``[1, S]``); its sidecar says so under
``"state"`` (names, width, what the state holds, the reset rules). :class:`HistoryOnnxModel`
keeps the state between calls: each :meth:`~HistoryOnnxModel.predict_one` feeds one sample and
keeps the state the graph returns, so the daemon updates it at the sample rate. An all-zero
state is "no history": the graph starts its history at the first sample it sees.

When the history is no longer the one the model should continue (:class:`HistoryResets`):
a model that is (re)activated starts fresh; so does a sample whose ``seq`` is not within
``max_gap`` of the last one fed (the stream skipped samples away from a section, the link lost
lines, the device restarted and counts from 0 again); and the rig link's ``connected``,
``lost`` and ``firmware_reset`` events reset it (a reconnected rig may have moved meanwhile).
A gap of a few samples does not reset: the shipped history model's state is a set of play
operators over the inputs, which are rate-independent, so a sample missed on a monotone move
changes nothing, while a reset forgets the direction of motion the model needs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator.model import CheckedOnnxModel, OnnxModel, has_width
from cdmsense.estimator.sidecar import ModelError, Sidecar, load_sidecar

STATE_IN = "state_in"
STATE_OUT = "state_out"
DEFAULT_MAX_GAP = 4  # samples: a longer gap in seq resets the history (see the module doc)
RESET_EVENTS = frozenset({"connected", "lost", "firmware_reset"})


def is_stateful(sidecar: Sidecar) -> bool:
    return isinstance(sidecar.raw.get("state"), dict)


def state_width(sidecar: Sidecar) -> int:
    """The state's width from the sidecar (``state.width``); ModelError when it is unusable."""
    spec = sidecar.raw.get("state")
    try:
        assert isinstance(spec, dict)
        width = int(spec["width"])
        names = (spec["input"], spec["output"])
    except (AssertionError, KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{sidecar.name}: its sidecar's state lacks width/input/output "
                         f"({exc!r})") from exc
    if names != (STATE_IN, STATE_OUT) or not 1 <= width <= 4096:
        raise ModelError(f"{sidecar.name}: state {names} of width {width}; a history model's "
                         f"state is {STATE_IN!r} -> {STATE_OUT!r}, width 1..4096")
    return width


def state_stride(sidecar: Sidecar) -> int:
    """Samples per kept state (``state.stride_samples``, 1 when absent); ModelError when it
    is not a whole number in 1..10000."""
    spec = sidecar.raw.get("state")
    value = spec.get("stride_samples", 1) if isinstance(spec, dict) else 1
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10000:
        raise ModelError(f"{sidecar.name}: state.stride_samples {value!r} is not a whole "
                         "number of samples in 1..10000")
    return value


class HistoryOnnxModel(CheckedOnnxModel):
    """A checked stateful session: :meth:`predict_one` feeds one sample and keeps the state."""

    def __init__(self, path: Path, *, threads: int = 1) -> None:
        super().__init__(path, threads=threads)
        # The graph reads and writes these buffers in place (IO binding): no array is made per
        # estimate, which takes ~4 µs off the p50 and about a third off the p99 against
        # session.run (bench/inference.py). The state ping-pongs between two buffers, one
        # binding per direction; `_cur` is the one the next estimate reads.
        self._buf = np.zeros((1, 4), dtype=np.float32)
        self._out = np.zeros((1, self.sidecar.output_width), dtype=np.float32)
        self._states = (np.zeros((1, self.width), dtype=np.float32),
                        np.zeros((1, self.width), dtype=np.float32))
        self._bindings = tuple(self._binding(self._states[k], self._states[1 - k])
                               for k in (0, 1))
        self._cur = 0
        # A history over rows (a TCN's buffer) keeps the state the graph returns only every
        # `stride_samples` calls, so its buffer spans the time of the rows it was trained on;
        # a rate-independent state (the play) keeps it every call (stride 1, the default).
        self.stride = state_stride(self.sidecar)
        self._tick = 0
        self.resets = 0
        for _ in range(8):  # a trial run: finite outputs, a state of the declared shape
            out = self.predict_one(512.0, 512.0, 50.0, 50.0)
        self._refuse_unless(out.shape == (self.sidecar.output_width,)
                            and bool(np.all(np.isfinite(out)))
                            and bool(np.all(np.isfinite(self._states[self._cur]))), out)
        self._warm_up()
        self.reset()
        self.resets = 0

    def _check_sidecar(self) -> None:
        self.width = state_width(self.sidecar)

    @property
    def state(self) -> np.ndarray:
        """A copy of the current state (``[1, S]`` float32; zeros: no history)."""
        return self._states[self._cur].copy()

    def _binding(self, state_in: np.ndarray, state_out: np.ndarray) -> Any:
        """A binding of the fixed buffers: the readings and ``state_in`` in, the output row
        and ``state_out`` out."""
        binding = self._session.io_binding()
        for name, buf in ((self._input, self._buf), (STATE_IN, state_in)):
            binding.bind_input(name, "cpu", 0, np.float32, list(buf.shape), buf.ctypes.data)
        for name, buf in ((self.sidecar.output_name, self._out), (STATE_OUT, state_out)):
            binding.bind_output(name, "cpu", 0, np.float32, list(buf.shape), buf.ctypes.data)
        return binding

    def _check_io(self) -> None:
        sc = self.sidecar
        where = self.path.name
        inputs = {i.name: i for i in self._session.get_inputs()}
        outputs = {o.name: o for o in self._session.get_outputs()}
        if set(inputs) != {sc.input_name, STATE_IN}:
            raise ModelError(f"{where}: the graph's inputs {sorted(inputs)} are not "
                             f"[{sc.input_name!r}, {STATE_IN!r}]")
        if set(outputs) != {sc.output_name, STATE_OUT}:
            raise ModelError(f"{where}: the graph's outputs {sorted(outputs)} are not "
                             f"[{sc.output_name!r}, {STATE_OUT!r}]")
        for kind, arg, width in (("input", inputs[sc.input_name], sc.input_width),
                                 ("output", outputs[sc.output_name], sc.output_width),
                                 ("input", inputs[STATE_IN], self.width),
                                 ("output", outputs[STATE_OUT], self.width)):
            if arg.type != "tensor(float)" or not has_width(arg, width):
                raise ModelError(f"{where}: {kind} {arg.name} is {arg.type} {list(arg.shape)}, "
                                 f"the sidecar says float32 [batch, {width}]")

    def reset(self) -> None:
        """Forget the history: the next sample starts it afresh."""
        self._states[self._cur].fill(0.0)
        self._tick = 0
        self.resets += 1

    @property
    def takes_depth(self) -> bool:
        """History models take the four readings, not the depth (see ``OnnxModel``)."""
        return False

    def predict_one(self, rl: float, rr: float, el_mm: float, er_mm: float) -> Any:
        """Feed one sample, keep the new state; the float32 output row."""
        buf = self._buf
        buf[0, 0] = rl
        buf[0, 1] = rr
        buf[0, 2] = el_mm
        buf[0, 3] = er_mm
        self._session.run_with_iobinding(self._bindings[self._cur])
        # Keeping the new state is reading the other buffer next time; not keeping it leaves
        # the graph to overwrite that buffer again.
        if self.stride == 1:
            self._cur ^= 1
        else:
            self._tick += 1
            if self._tick >= self.stride:
                self._tick = 0
                self._cur ^= 1
        return self._out[0].copy()

    def predict_sequence(self, x: np.ndarray) -> np.ndarray:
        """Rows of one trial in order, from no history: the outputs (float64), one per row
        (the state kept after every row, whatever the stride: rows are what it trained on)."""
        self.reset()
        stride, self.stride = self.stride, 1
        try:
            rows = np.asarray(x, dtype=np.float64).reshape(-1, 4)
            out = np.empty((len(rows), self.output_width))
            for i, r in enumerate(rows):
                out[i] = self.predict_one(*map(float, r))
        finally:
            self.stride = stride
            self.reset()
        return out


def load_model(path: Path, *, threads: int = 1) -> OnnxModel | HistoryOnnxModel:
    """The right session for a model file: stateful when its sidecar has a ``state``."""
    sidecar = load_sidecar(Path(path)) if Path(path).is_file() else None
    if sidecar is not None and is_stateful(sidecar):
        return HistoryOnnxModel(path, threads=threads)
    return OnnxModel(path, threads=threads)


class HistoryResets:
    """The reset rules of a stateful model's history (see the module doc), thread-safe."""

    def __init__(self, reset: Callable[[], None], *, max_gap: int = DEFAULT_MAX_GAP) -> None:
        if max_gap < 1:
            raise ValueError("max_gap must be at least 1 sample")
        self._reset = reset
        self.max_gap = max_gap
        self._last_seq: int | None = None
        self._lock = threading.Lock()
        self.by_reason: dict[str, int] = {"activate": 0, "gap": 0, "link": 0}

    def reset(self, reason: str) -> None:
        with self._lock:
            self._last_seq = None
            self._reset()
            self.by_reason[reason] = self.by_reason.get(reason, 0) + 1

    def note_seq(self, seq: int) -> None:
        """Before a sample is fed: reset when ``seq`` does not follow the last one closely
        (mod 2^32, as the protocol counts)."""
        with self._lock:
            last = self._last_seq
            self._last_seq = seq
            if last is None:
                return
            step = (seq - last) % 2**32
            if 1 <= step <= self.max_gap:
                return
            self._reset()
            self.by_reason["gap"] += 1

    def on_link_event(self, kind: str) -> None:
        if kind in RESET_EVENTS:
            self.reset("link")
