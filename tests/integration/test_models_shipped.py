"""The shipped models load, answer within budget and meet their recorded metrics on a fresh
twin campaign (another seed, one repeat per section at 20-step increments to stay quick)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cdmsense.estimator import Estimator, OnnxModel
from cdmsense.estimator.timing import time_model
from cdmsense.training.dataset import Dataset, inputs_of, load_dataset
from cdmsense.training.evaluate import evaluate_command, score
from cdmsense.training.twin_data import TwinCampaign, generate_campaign

pytestmark = pytest.mark.slow

MODELS = Path(__file__).resolve().parents[2] / "models"
SHIPPED = ("paper", "fast", "full")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    path = generate_campaign(tmp_path_factory.mktemp("fresh") / "fresh.zip", seed=2024,
                             campaign=TwinCampaign(repeats=1, increment=20))
    return load_dataset(path)


def test_registry_holds_the_shipped_models() -> None:
    est = Estimator([MODELS])
    rows = {r["name"]: r for r in est.models()}
    for name in SHIPPED:
        assert rows[name]["ok"], rows[name]["error"]
        assert (MODELS / f"{name}.onnx").stat().st_size < 20e6
    assert est.active_name == "fast"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_model_meets_its_recorded_metrics(name: str, fresh: Dataset) -> None:
    model = OnnxModel(MODELS / f"{name}.onnx")
    recorded = model.sidecar.metrics["test"]
    got = score(fresh.trials, model.sidecar.variant, model.predict)
    assert got["total_mean_mm"] <= 1.5 * recorded["total_mean_mm"] + 0.02, (got, recorded)
    # Errors grow from base to tip (Table I). Joint 1 is left out of the comparison: the
    # campaign's first trial (section 1) runs on virgin sensors, whose flat reading is ~8 ADC
    # counts below every later trial's (the RFS play keeps ~0.015 rad once it has been bent;
    # docs/training.md), and a single-repeat campaign weighs that trial fully.
    assert got["mean_mm"][4] > got["mean_mm"][1]
    assert got["mean_mm"][0] < 0.5
    if name != "full":
        assert got["total_mean_mm"] <= 0.968  # the paper's figure
        assert got["r2"] >= 0.998


def test_fast_model_is_much_faster_than_the_paper_model(fresh: Dataset) -> None:
    x = inputs_of(fresh.trials)
    paper = time_model(OnnxModel(MODELS / "paper.onnx"), x, 1000)
    fast = time_model(OnnxModel(MODELS / "fast.onnx"), x, 3000)
    # The targets (10x, p99 <= 100 us) are bench/inference.py's to show on a quiet machine;
    # here, with other tests sharing the cores, only a clear margin is asked for.
    assert fast["p50_us"] * 4 < paper["p50_us"]
    assert fast["p99_us"] < 1000.0


def test_estimator_predicts_each_section(fresh: Dataset) -> None:
    est = Estimator([MODELS], active="paper")
    for trial in fresh.trials:
        rl, rr, el, er = trial.inputs[trial.rows // 4]
        e = est.predict(rl, rr, el, er, trial.section)
        want = trial.joints_mm[trial.rows // 4, trial.section - 1]
        assert np.hypot(e.joints[0].x_mm - want[0], e.joints[0].y_mm - want[1]) < 1.0
    est.activate("full")
    assert len(est.predict(600, 512, 50, 52, 3).joints) == 5
    assert est.status()["p99_us"] < est.status()["budget_us"] * 5


def test_evaluate_command_prints_table_i(fresh: Dataset, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    for f in MODELS.glob("fast.*"):
        if f.suffix in (".onnx", ".json"):
            shutil.copy(f, tmp_path / f.name)
    rc = evaluate_command(tmp_path / "fast.onnx", fresh.path, as_json=False)
    out = capsys.readouterr().out
    assert rc == 0 and "| fast (this model) | mean (mm) |" in out
    assert "| paper (Table I) | mean (mm) | 0.238 |" in out
    report = json.loads((tmp_path / "fast.report-fresh.json").read_text())
    assert [r["name"] for r in report["table_i"]][1:] == [
        "linear least squares", "polynomial ridge (deg 4)", "paper (Table I)"]
    assert (tmp_path / "fast-fresh.fig7.png").is_file()
    assert (tmp_path / "fast-fresh.fig8.png").is_file()
