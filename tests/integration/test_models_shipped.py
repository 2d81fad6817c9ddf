"""The shipped models load, answer within budget and meet their recorded figures on a fresh
realistic twin campaign (another seed, two repeats per section at 20-step increments to stay
quick), and the evaluation committed in docs/data is the one of these models."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cdmsense.estimator import Estimator, OnnxModel
from cdmsense.estimator.timing import time_model
from cdmsense.sim.params import TwinParams
from cdmsense.training.dataset import Dataset, inputs_of, load_dataset, targets_of
from cdmsense.training.evaluate import evaluate_command, score
from cdmsense.training.twin_data import TwinCampaign, generate_campaign

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "models"
SHIPPED = ("paper", "fast", "full")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    path = generate_campaign(tmp_path_factory.mktemp("fresh") / "fresh.zip",
                             params=TwinParams.realistic(2024),
                             campaign=TwinCampaign(repeats=2, increment=20))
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
    sc = model.sidecar.raw
    assert sc["dataset"]["twin"]["params"]["rfs_model"] == "strain"  # the realistic profile
    recorded = model.sidecar.metrics["test"]
    got = score(fresh.trials, model.sidecar.variant, model.predict)
    # Ten fresh trials against one held-out trial per section: within a factor of the record.
    assert got["total_mean_mm"] <= 2.0 * recorded["total_mean_mm"] + 0.1, (got, recorded)
    assert got["mean_mm"][4] > got["mean_mm"][0]  # base to tip (Table I)
    if name == "fast":
        assert got["total_mean_mm"] <= 0.6  # the best shipped model: half the paper's, nearly


def test_the_committed_evaluation_is_of_these_models() -> None:
    for name in SHIPPED:
        report = json.loads((ROOT / f"docs/data/evaluation/{name}/report.json").read_text())
        assert report["model"] == name
        sidecar = json.loads((MODELS / f"{name}.json").read_text())
        assert report["trained_on"]["content_sha256"] == sidecar["dataset"]["content_sha256"]
        assert report["training"]["best_epoch"] == sidecar["training"]["best_epoch"]


def test_fast_model_is_much_faster_than_the_paper_model(fresh: Dataset) -> None:
    x = inputs_of(fresh.trials)
    paper = time_model(OnnxModel(MODELS / "paper.onnx"), x, 1000)
    fast = time_model(OnnxModel(MODELS / "fast.onnx"), x, 3000)
    # The targets (10x, p99 <= 100 us) are bench/inference.py's to show on a quiet machine;
    # here, with other tests sharing the cores, only a clear margin of the medians is asked
    # for: a wall-clock p99 is the cores' (a CI run under load saw 2288 us), not the model's.
    assert fast["p50_us"] * 4 < paper["p50_us"]


def test_estimator_predicts_each_section(fresh: Dataset) -> None:
    est = Estimator([MODELS], active="paper")
    errors = []
    for trial in fresh.trials:
        rl, rr, el, er = trial.inputs[trial.rows // 4]
        e = est.predict(rl, rr, el, er, trial.section)
        want = targets_of([trial], "paper")[trial.rows // 4]
        errors.append(np.hypot(e.joints[0].x_mm - want[0], e.joints[0].y_mm - want[1]))
    assert float(np.median(errors)) < 2.0
    est.activate("full")
    assert len(est.predict(600, 512, 50, 52, 3).joints) == 5
    assert est.status()["p99_us"] < est.status()["budget_us"] * 5


def test_evaluate_command_prints_table_i(fresh: Dataset, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    moved = tmp_path / "model"
    moved.mkdir()
    for f in MODELS.glob("fast.*"):
        if f.suffix in (".onnx", ".json"):
            shutil.copy(f, moved / f.name)
    out = tmp_path / "eval"
    rc = evaluate_command(moved / "fast.onnx", [f"fresh={fresh.path}"], as_json=False, out=out)
    text = capsys.readouterr().out
    assert rc == 0 and "| **fast (this model)** |" in text
    assert "| paper (Table I) | 0.238 |" in text
    report = json.loads((out / "report.json").read_text())
    (s,) = report["sets"]
    assert [r["name"] for r in s["table_i"]][1:3] == [
        "linear least squares", "polynomial ridge (deg 4)"]
    assert "stored in the model's sidecar" in report["baselines_fitted"]
    assert {r["subset"] for r in s["ablation"]} >= {"encoders", "rfs_mean_position"}
    assert (out / "fast.fig7.png").is_file()


def test_the_scan_fusion_report_is_of_the_shipped_reading_model_and_network() -> None:
    # docs/data/scan-fusion.json (scripts/evaluate_scan_fusion.sh) must be regenerated after
    # `make model` changes models/scan-fusion.json or models/full.onnx.
    import hashlib

    report = json.loads((ROOT / "docs/data/scan-fusion.json").read_text())
    assert report["model_sha256"] == hashlib.sha256(
        (MODELS / "scan-fusion.json").read_bytes()).hexdigest()
    assert report["full_model_sha256"] == hashlib.sha256(
        (MODELS / "full.onnx").read_bytes()).hexdigest()
    for entry in report["sets"].values():
        assert entry["scan_fusion"]["n_trials"] >= 5


def test_the_scan_intervals_report_is_of_the_shipped_reading_model() -> None:
    # docs/data/scan-intervals.json (scripts/evaluate_scan_fusion.sh) must be regenerated after
    # `make model` changes models/scan-fusion.json (its fit or its intervals' calibration).
    import hashlib

    report = json.loads((ROOT / "docs/data/scan-intervals.json").read_text())
    shipped = MODELS / "scan-fusion.json"
    assert report["model_sha256"] == hashlib.sha256(shipped.read_bytes()).hexdigest()
    assert report["scale"] == json.loads(shipped.read_text())["intervals"]["scale"]
    for entry in report["sets"].values():
        assert entry["every_shown_row"]["total"]["n_trials"] >= 5
