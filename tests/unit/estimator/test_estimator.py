"""The estimator: checked models, the registry, predict, atomic activation, latency, metrics."""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import pytest
from prometheus_client import CollectorRegistry, generate_latest

from cdmsense.estimator import Estimator, ModelError, NoActiveModel, OnnxModel, UnknownModel
from support.onnx_models import ModelFactory, linear_onnx


def test_model_predicts_through_the_session(make_model: ModelFactory) -> None:
    m = OnnxModel(make_model("lin"))
    out = m.predict_one(1.0, 2.0, 3.0, 4.0)
    assert list(out) == [1.0, 4.0]  # y = (1·R_L, 2·R_R)
    assert m.predict([[1, 2, 3, 4], [2, 2, 2, 2]]).shape == (2, 2)


def test_missing_sidecar_is_refused(make_model: ModelFactory) -> None:
    path = make_model("lonely")
    path.with_suffix(".json").unlink()
    with pytest.raises(ModelError, match=r"lonely\.onnx: no sidecar lonely\.json"):
        OnnxModel(path)


def test_broken_onnx_is_refused(make_model: ModelFactory) -> None:
    with pytest.raises(ModelError, match="ONNX Runtime cannot load it"):
        OnnxModel(make_model("junk", data=b"not an onnx file at all"))


def test_onnx_replaced_behind_the_sidecar_is_refused(make_model: ModelFactory) -> None:
    path = make_model("swapped")
    path.write_bytes(linear_onnx(2, scale=2.0))
    with pytest.raises(ModelError, match="not the one its sidecar describes"):
        OnnxModel(path)


def test_inputs_and_outputs_must_match_the_sidecar(make_model: ModelFactory) -> None:
    with pytest.raises(ModelError, match=r"graph's inputs \['x'\] do not match"):
        OnnxModel(make_model("in", data=linear_onnx(2, input_name="x")))
    with pytest.raises(ModelError, match=r"graph's outputs \['y'\] do not match"):
        OnnxModel(make_model("out", data=linear_onnx(2, output_name="y")))
    with pytest.raises(ModelError, match=r"has shape \['batch', 10\], the sidecar says"):
        OnnxModel(make_model("width", data=linear_onnx(10)))


def test_sidecar_that_is_not_ours_is_refused(make_model: ModelFactory) -> None:
    path = make_model("other")
    path.with_suffix(".json").write_text(json.dumps({"format": "something/else"}))
    with pytest.raises(ModelError, match="not a cdmsense-model/1 sidecar"):
        OnnxModel(path)


def test_registry_prefers_fast_and_lists_broken_models(make_model: ModelFactory,
                                                       tmp_path: Path) -> None:
    make_model("paper")
    make_model("fast")
    broken = make_model("broken")
    broken.with_suffix(".json").unlink()
    est = Estimator([tmp_path])
    assert est.active_name == "fast"
    rows = {r["name"]: r for r in est.models()}
    assert rows["fast"]["active"] and rows["paper"]["ok"]
    assert not rows["broken"]["ok"] and "no sidecar" in rows["broken"]["error"]
    assert rows["paper"]["metrics"]["total_mean_mm"] == 0.1
    with pytest.raises(ModelError):
        est.activate("broken")
    with pytest.raises(UnknownModel, match="no model named 'nope'"):
        est.activate("nope")
    assert est.active_name == "fast"


def test_first_folder_wins(make_model: ModelFactory, tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    make_model("m", folder=a, scale=1.0)
    make_model("m", folder=b, scale=3.0)
    est = Estimator([a, b], active="m")
    assert est.predict(1, 1, 1, 1, 1).joints[0].x_mm == 1.0


def test_predict_paper_and_full(make_model: ModelFactory, tmp_path: Path) -> None:
    make_model("paper")
    make_model("full", "full")
    est = Estimator([tmp_path], active="paper")
    e = est.predict(1.0, 2.0, 3.0, 4.0, 3)
    assert [(j.n, j.x_mm, j.y_mm) for j in e.joints] == [(3, 1.0, 4.0)]
    assert e.joints_mm == {3: (1.0, 4.0)} and e.latency_us > 0
    est.activate("full")
    e = est.predict(1.0, 2.0, 3.0, 4.0, 3)
    assert [j.n for j in e.joints] == [1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="section 6"):
        est.predict(1, 1, 1, 1, 6)


def test_activate_a_file_path(make_model: ModelFactory, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    path = make_model("mine", folder=elsewhere)
    est = Estimator([tmp_path / "none"], active=path)
    assert est.active_name == "mine"


def test_no_model(tmp_path: Path) -> None:
    est = Estimator([tmp_path])
    assert est.status()["active"] is None
    with pytest.raises(NoActiveModel):
        est.predict(1, 1, 1, 1, 1)


def test_activate_swaps_without_interrupting_a_stream(make_model: ModelFactory,
                                                      tmp_path: Path) -> None:
    make_model("one", scale=1.0)
    make_model("two", scale=2.0)
    est = Estimator([tmp_path], active="one")
    stop = threading.Event()
    seen: set[float] = set()
    errors: list[BaseException] = []

    def stream() -> None:
        while not stop.is_set():
            try:
                seen.add(est.predict(1.0, 1.0, 1.0, 1.0, 1).joints[0].x_mm)
            except BaseException as exc:  # any failure mid-swap is a bug
                errors.append(exc)
                return

    worker = threading.Thread(target=stream)
    worker.start()
    try:
        for _ in range(10):
            est.activate("two")
            est.activate("one")
    finally:
        stop.set()
        worker.join(5)
    assert not errors and seen <= {1.0, 2.0}


def test_status_latency_and_budget_warning(make_model: ModelFactory, tmp_path: Path,
                                           caplog: pytest.LogCaptureFixture) -> None:
    make_model("m")
    est = Estimator([tmp_path], active="m", budget_us=0.001)
    with caplog.at_level(logging.WARNING, logger="cdmsense.estimator.estimator"):
        for _ in range(600):
            est.predict(1, 2, 3, 4, 1)
    s = est.status()
    assert s["active"] == "m" and s["calls"] == 600 and s["budget_us"] == 0.001
    assert 0 < s["p50_us"] <= s["p99_us"]
    assert s["warnings"] == 1 and s["over_budget"]
    assert sum("over the" in r.message for r in caplog.records) == 1  # once, not per check


def test_the_cpu_clock_tells_a_slow_model_from_a_call_that_waited(
        make_model: ModelFactory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    make_model("m")
    plain = Estimator([tmp_path], active="m")
    plain.predict(1, 2, 3, 4, 1)
    assert plain.status()["cpu_p50_us"] is None and plain.status()["cpu_p99_us"] is None
    est = Estimator([tmp_path], active="m", cpu_clock=True, window=20)
    for _ in range(20):
        est.predict(1, 2, 3, 4, 1)
    s = est.status()
    assert 0 < s["cpu_p50_us"] <= s["cpu_p99_us"]
    # A call that waits (here asleep: off the CPU, as a thread waiting for a core is) shows in
    # the wall-clock figures and not in the CPU ones.
    model = est._active.model  # type: ignore[union-attr]
    compute = model.predict_one

    def waits(*args: float) -> object:
        time.sleep(0.003)
        return compute(*args)

    monkeypatch.setattr(model, "predict_one", waits)
    for _ in range(20):  # the window's 20 calls, all of them waiting
        est.predict(1, 2, 3, 4, 1)
    s = est.status()
    assert s["p50_us"] >= 3000 and s["cpu_p50_us"] < 1000, s


def test_collect_metrics_prometheus(make_model: ModelFactory, tmp_path: Path) -> None:
    make_model("m")
    est = Estimator([tmp_path], active="m")
    for _ in range(50):
        est.predict(1, 2, 3, 4, 1)

    class Collector:
        def collect(self):  # type: ignore[no-untyped-def]
            yield from est.collect_metrics()

    reg = CollectorRegistry()
    reg.register(Collector())
    text = generate_latest(reg).decode()
    assert 'cdmsense_estimator_latency_seconds_count{model="m"} 50.0' in text
    assert 'cdmsense_estimator_active_model{model="m"} 1.0' in text
    assert "cdmsense_estimator_budget_seconds 0.001" in text
