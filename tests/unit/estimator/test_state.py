"""History models (estimator.state): the state carried between calls, and when it is reset.

The model here is a counter built with onnx.helper: ``state_out = state_in + 1`` and the joint
is ``(state_out[0], state_out[1])``, so each answer says how many samples the history holds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cdmsense.estimator import Estimator, ModelError
from cdmsense.estimator.state import HistoryOnnxModel, HistoryResets, load_model
from cdmsense.training.export import sidecar_io, write_model

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

WIDTH = 3


def counter_onnx(width: int = WIDTH, state_out: str = "state_out") -> bytes:
    pick = np.zeros((width, 2), dtype=np.float32)
    pick[0, 0] = pick[1, 1] = 1.0
    graph = helper.make_graph(
        [helper.make_node("Add", ["state_in", "one"], [state_out]),
         helper.make_node("MatMul", [state_out, "pick"], ["counted"]),
         helper.make_node("MatMul", ["rfs_encoders", "zero"], ["ignored"]),
         helper.make_node("Add", ["counted", "ignored"], ["joints_mm"])],
        "counter",
        [helper.make_tensor_value_info("rfs_encoders", TensorProto.FLOAT, ["batch", 4]),
         helper.make_tensor_value_info("state_in", TensorProto.FLOAT, ["batch", width])],
        [helper.make_tensor_value_info("joints_mm", TensorProto.FLOAT, ["batch", 2]),
         helper.make_tensor_value_info(state_out, TensorProto.FLOAT, ["batch", width])],
        [numpy_helper.from_array(np.ones((1, width), dtype=np.float32), "one"),
         numpy_helper.from_array(pick, "pick"),
         numpy_helper.from_array(np.zeros((4, 2), dtype=np.float32), "zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return bytes(model.SerializeToString())


def write_counter(folder: Path, name: str = "history", *, data: bytes | None = None,
                  width: int = WIDTH, stride: Any = None) -> Path:
    state: dict[str, Any] = {"input": "state_in", "output": "state_out", "width": width}
    if stride is not None:
        state["stride_samples"] = stride
    meta = {"variant": "fast", **sidecar_io("fast"),
            "state": state,
            "architecture": {"width": 0, "precision": "fp32", "parameters": 0},
            "dataset": {"source": "test", "path": "-", "manifest_sha256": None}}
    return write_model(folder, name, data if data is not None else counter_onnx(), meta)


def count(est: Estimator, seq: int) -> float:
    est.note_seq(seq)
    return est.predict(500.0, 500.0, 37.0, 37.0, 2).joints[0].x_mm


def test_the_state_is_carried_from_call_to_call_and_reset(tmp_path: Path) -> None:
    model = load_model(write_counter(tmp_path))
    assert isinstance(model, HistoryOnnxModel)
    assert [float(model.predict_one(1, 2, 3, 4)[0]) for _ in range(3)] == [1.0, 2.0, 3.0]
    model.reset()
    assert float(model.predict_one(1, 2, 3, 4)[1]) == 1.0
    out = model.predict_sequence(np.zeros((4, 4)))
    assert out[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert np.all(model.state == 0)  # a sequence leaves no history behind


def test_a_history_model_without_its_state_io_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="outputs"):
        HistoryOnnxModel(write_counter(tmp_path, "bad", data=counter_onnx(state_out="s")))
    with pytest.raises(ModelError, match="state_in"):
        HistoryOnnxModel(write_counter(tmp_path, "narrow", width=5))


def test_reset_rules_gap_wraparound_and_link_events() -> None:
    calls: list[int] = []
    rules = HistoryResets(lambda: calls.append(1), max_gap=4)
    for seq in (10, 11, 12, 14, 18):  # steps of 1, 1, 2, 4: within the gap allowed
        rules.note_seq(seq)
    assert not calls
    rules.note_seq(23)  # 5 samples missed
    assert len(calls) == 1 and rules.by_reason["gap"] == 1
    rules.note_seq(2**32 - 1)  # backwards (a restarted device): a gap
    rules.note_seq(0)  # mod 2^32: the next sample
    assert len(calls) == 2
    rules.note_seq(0)  # the same seq again is not a successor
    assert len(calls) == 3
    rules.on_link_event("device_event")
    assert len(calls) == 3
    for kind in ("lost", "connected", "firmware_reset"):
        rules.on_link_event(kind)
    assert len(calls) == 6 and rules.by_reason["link"] == 3
    rules.note_seq(100)  # after a reset the first seq starts afresh
    rules.note_seq(101)
    assert len(calls) == 6
    with pytest.raises(ValueError):
        HistoryResets(lambda: None, max_gap=0)


def test_the_estimator_keeps_history_per_active_model(tmp_path: Path) -> None:
    write_counter(tmp_path, "history")
    est = Estimator([tmp_path], active="history")
    assert [count(est, s) for s in (1, 2, 3)] == [1.0, 2.0, 3.0]
    assert count(est, 9) == 1.0  # a gap of 6 samples: history started again
    est.on_link_event("connected")  # a reconnected rig
    assert count(est, 10) == 1.0
    assert count(est, 11) == 2.0
    est.activate("history")  # activated again: a fresh session, no history
    assert count(est, 12) == 1.0
    status = est.status()
    assert status["history_resets"] == {"activate": 1, "gap": 0, "link": 0}
    rows = {r["name"]: r for r in est.models()}
    assert rows["history"]["ok"]


def test_a_stateless_model_ignores_seq_and_link_events(make_model: Any) -> None:
    est = Estimator([make_model("lin").parent], active="lin")
    est.note_seq(5)
    est.note_seq(500)
    est.on_link_event("lost")
    assert est.predict(1.0, 2.0, 3.0, 4.0, 1).joints[0].x_mm == 1.0
    assert est.status()["history_resets"] is None


def test_a_stride_keeps_the_state_every_n_samples(tmp_path: Path) -> None:
    """``state.stride_samples`` N: the state the graph returns is kept on every N-th call only
    (a history trained over rows, stepped at the rows' pace), and over rows on every row."""
    model = HistoryOnnxModel(write_counter(tmp_path, stride=3))
    assert model.stride == 3
    got = [float(model.predict_one(1, 2, 3, 4)[0]) for _ in range(7)]
    # kept after calls 3 and 6: each answer is the kept count + 1
    assert got == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 3.0]
    model.reset()  # also restarts the count of calls
    assert [float(model.predict_one(1, 2, 3, 4)[0]) for _ in range(3)] == [1.0, 1.0, 1.0]
    assert model.predict_sequence(np.zeros((4, 4)))[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert model.stride == 3


@pytest.mark.parametrize("stride", [0, -1, 2.5, True, "20", 10001])
def test_a_bad_stride_is_refused(tmp_path: Path, stride: Any) -> None:
    with pytest.raises(ModelError, match="stride_samples"):
        HistoryOnnxModel(write_counter(tmp_path, stride=stride))


def test_the_bound_buffers_answer_as_session_run_does_on_the_shipped_model() -> None:
    """The IO-bound estimate equals a plain ``session.run`` with the state kept by hand, every
    ``stride_samples`` calls, and each answer is the caller's own array."""
    import onnxruntime as ort

    path = Path(__file__).resolve().parents[3] / "models" / "history.onnx"
    model = HistoryOnnxModel(path)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    state = np.zeros((1, model.width), dtype=np.float32)
    rows = np.random.default_rng(3).uniform([400, 400, 30, 30], [620, 620, 90, 90], (70, 4))
    answers = []
    for i, r in enumerate(rows):
        got = model.predict_one(*map(float, r))
        want, new_state = session.run(None, {"rfs_encoders": r[None].astype(np.float32),
                                             "state_in": state})
        if (i + 1) % model.stride == 0:
            state = new_state
        np.testing.assert_array_equal(got, want[0])
        answers.append(got)
    assert model.stride > 1 and len({a.tobytes() for a in answers}) == len(answers)
    np.testing.assert_array_equal(model.state, state)
    model.reset()
    assert not model.state.any()
