"""One ONNX model and its sidecar, loaded into an ONNX Runtime session and checked.

A model is refused (:class:`~cdmsense.estimator.sidecar.ModelError`, naming the file and what
is wrong) when its sidecar is missing or malformed, when the ONNX file is not the one the sidecar
describes (sha256), when ONNX Runtime cannot load it, when its input or output names, types or
widths differ from the sidecar's, or when a trial inference does not give finite numbers of the
declared shape.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnxruntime as ort

from cdmsense.estimator.sidecar import ModelError, Sidecar, load_sidecar

FloatArray = npt.NDArray[np.float64]
WARMUP_CALLS = 32


def session_options(threads: int) -> Any:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # A single-threaded session must not spin a thread pool waiting for work.
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return opts


def checked_session(path: Path, sidecar: Sidecar, threads: int) -> Any:
    """The ONNX Runtime session of the model file ``path``; :class:`ModelError` when the file is
    not the one ``sidecar`` describes (sha256) or ONNX Runtime cannot load it. Shared by the
    stateless and the history models, which check their inputs and outputs themselves."""
    data = path.read_bytes()
    want = sidecar.raw.get("onnx_sha256")
    got = hashlib.sha256(data).hexdigest()
    if want is not None and want != got:
        raise ModelError(f"{path.name}: the ONNX file is not the one its sidecar "
                         f"describes (sha256 {got[:12]}…, the sidecar says {str(want)[:12]}…)")
    try:
        return ort.InferenceSession(data, session_options(threads),
                                    providers=["CPUExecutionProvider"])
    except Exception as exc:  # ORT raises its own Fail/InvalidProtobuf/... types
        raise ModelError(f"{path.name}: ONNX Runtime cannot load it: "
                         f"{type(exc).__name__}: {str(exc).strip()[:300]}") from exc


def has_width(arg: Any, width: int) -> bool:
    """Whether a graph's input or output (``session.get_inputs()[k]``) is ``[batch, width]``
    (a named, symbolic second axis passes: the first inference checks it)."""
    shape = list(arg.shape)
    return len(shape) == 2 and (not isinstance(shape[1], int) or shape[1] == width)


class CheckedOnnxModel:
    """What the stateless and the history model share: the model file and its sidecar, a
    session of ``threads`` threads whose graph the subclass checks against the sidecar
    (:meth:`_check_io`), the name and output width, and the warm-up. Each subclass keeps its own
    :meth:`predict_one`, the hot path, free of any indirection.

    A plain base class, not an ``abc.ABC``: the estimator tells the two apart with
    ``isinstance`` on every estimate, and ``ABCMeta``'s instance check is slower than type's."""

    def __init__(self, path: Path, *, threads: int = 1) -> None:
        self.path = Path(path)
        self._name = self.path.stem  # read on every estimate: Path.stem costs ~1 µs a call
        if not self.path.is_file():
            raise ModelError(f"{self.path}: no such model file")
        self.sidecar: Sidecar = load_sidecar(self.path)
        self._check_sidecar()
        self._session = checked_session(self.path, self.sidecar, threads)
        self.threads = threads
        self._check_io()
        self._input = self.sidecar.input_name
        self._output = self.sidecar.output_name

    @property
    def name(self) -> str:
        return self._name

    @property
    def output_width(self) -> int:
        return self.sidecar.output_width

    def _check_sidecar(self) -> None:
        """What a subclass reads from the sidecar before the session is made (nothing here)."""

    def _check_io(self) -> None:
        """:class:`ModelError` when the graph's inputs and outputs are not the sidecar's."""
        raise NotImplementedError

    def predict_one(self, rl: float, rr: float, el_mm: float, er_mm: float) -> Any:
        """One sample; the float32 output row."""
        raise NotImplementedError

    def _refuse_unless(self, ok: bool, out: Any) -> None:
        """:class:`ModelError` when a trial inference (``out``) was not ``ok``."""
        if not ok:
            raise ModelError(f"{self.path.name}: a trial inference gave {out.shape} "
                             f"{out.ravel()[:4]}, not {self.sidecar.output_width} finite values")

    def _warm_up(self) -> None:
        for _ in range(WARMUP_CALLS):  # the first calls of a fresh session are ~10x slower
            self.predict_one(512.0, 512.0, 50.0, 50.0)


class OnnxModel(CheckedOnnxModel):
    """A checked, ready session: :meth:`predict_one` for the stream, :meth:`predict` for batches."""

    def __init__(self, path: Path, *, threads: int = 1) -> None:
        super().__init__(path, threads=threads)
        self._width = self.sidecar.input_width
        self._buf = np.zeros((1, self._width), dtype=np.float32)
        probe = self.predict(np.array([[512.0, 512.0, 50.0, 50.0, 50.0][:self._width]]))
        self._refuse_unless(probe.shape == (1, self.sidecar.output_width)
                            and bool(np.all(np.isfinite(probe))), probe)
        self._warm_up()

    def _check_io(self) -> None:
        sc = self.sidecar
        inputs = self._session.get_inputs()
        outputs = self._session.get_outputs()
        where = self.path.name
        if [i.name for i in inputs] != [sc.input_name]:
            raise ModelError(f"{where}: the graph's inputs {[i.name for i in inputs]} do not "
                             f"match the sidecar's [{sc.input_name!r}]")
        if not outputs or outputs[0].name != sc.output_name:
            raise ModelError(f"{where}: the graph's outputs {[o.name for o in outputs]} do not "
                             f"match the sidecar's [{sc.output_name!r}]")
        for kind, arg, width in (("input", inputs[0], sc.input_width),
                                 ("output", outputs[0], sc.output_width)):
            if arg.type != "tensor(float)":
                raise ModelError(f"{where}: {kind} {arg.name} is {arg.type}, not float32")
            if not has_width(arg, width):
                raise ModelError(f"{where}: {kind} {arg.name} has shape {list(arg.shape)}, the "
                                 f"sidecar says [batch, {width}]")

    @property
    def takes_depth(self) -> bool:
        return self.sidecar.takes_depth

    def predict(self, x: FloatArray) -> FloatArray:
        """Rows of ``(R_L, R_R, E_L, E_R)`` → rows of outputs in mm (float64). A depth model
        takes ``(R_L, R_R, E_L, E_R, depth_mm)``; given four columns it gets the encoders'
        mean as the depth (:func:`with_depth`)."""
        arr = np.asarray(x, dtype=np.float64)
        if self._width == 5 and arr.ndim == 2 and arr.shape[1] == 4:
            arr = with_depth(arr)
        arr32 = np.ascontiguousarray(arr.astype(np.float32).reshape(-1, self._width))
        out = self._session.run([self._output], {self._input: arr32})[0]
        return np.asarray(out, dtype=np.float64)

    def predict_one(self, rl: float, rr: float, el_mm: float, er_mm: float,
                    depth_mm: float | None = None) -> Any:
        """One sample, no allocation on the way in; the float32 output row. ``depth_mm`` only
        reaches a depth model (None: the encoders' mean)."""
        buf = self._buf
        buf[0, 0] = rl
        buf[0, 1] = rr
        buf[0, 2] = el_mm
        buf[0, 3] = er_mm
        if self._width == 5:
            buf[0, 4] = (el_mm + er_mm) / 2.0 if depth_mm is None else depth_mm
        return self._session.run([self._output], {self._input: buf})[0][0]


def with_depth(x: FloatArray) -> FloatArray:
    """``(R_L, R_R, E_L, E_R)`` rows with the sensors' depth appended, mm: the encoders' mean
    (bending moves E_L and E_R by equal and opposite amounts, so their mean is the depth)."""
    x = np.asarray(x, dtype=np.float64)
    return np.concatenate([x, ((x[:, 2] + x[:, 3]) / 2.0)[:, None]], axis=1)
