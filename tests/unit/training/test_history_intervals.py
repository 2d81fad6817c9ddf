"""The history model's 90 % intervals (training/history_intervals.py) on a real tiny TCN: the
block goes into its sidecar (the ONNX file untouched), calibrated on the split's validation and
test trials fed row by row, never a trained-on trial; the estimator carries it; the coverage
report has its row classes; a campaign without the model's held-out trials is refused."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torch")

from cdmsense.estimator import Estimator
from cdmsense.estimator.intervals import radii_of
from cdmsense.estimator.state import HistoryOnnxModel
from cdmsense.training.dataset import load_dataset, split_by_trial, targets_of
from cdmsense.training.history import HISTORY_CONFIG
from cdmsense.training.history_intervals import (
    calibrate_history,
    classes_markdown,
    coverage_report,
    held_out_trials,
    history_errors,
    main,
)
from cdmsense.training.history_tcn import fit_tcn, write_tcn_model
from cdmsense.training.intervals import calibrate, joint_scales


@pytest.fixture(scope="module")
def tcn(small_archive: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    data = load_dataset(small_archive)
    split = split_by_trial(data.trials, 0, validation_fraction=0.2, test_fraction=0.2)
    fitted = fit_tcn(data.subset(split.train), data.subset(split.validation),
                     replace(HISTORY_CONFIG, width=16, batch_size=128), epochs=2, channels=8)
    out = tmp_path_factory.mktemp("tcn")
    path, _ = write_tcn_model(fitted, out, "tcn", data, split, data.subset(split.test))
    return path, data, split


@pytest.fixture(scope="module")
def calibrated(tcn: Any, tmp_path_factory: pytest.TempPathFactory) -> Any:
    path, data, _ = tcn
    folder = tmp_path_factory.mktemp("calibrated")
    for suffix in (".onnx", ".json"):
        shutil.copy(path.with_suffix(suffix), folder / f"tcn{suffix}")
    onnx = folder / "tcn.onnx"
    before = hashlib.sha256(onnx.read_bytes()).hexdigest()
    block = calibrate_history(onnx, data)
    assert hashlib.sha256(onnx.read_bytes()).hexdigest() == before
    return onnx, block


def test_the_sidecar_gains_its_block_from_held_out_trials_only(tcn: Any,
                                                               calibrated: Any) -> None:
    path, data, split = tcn
    onnx, block = calibrated
    before = json.loads(path.with_suffix(".json").read_text())
    after = json.loads(onnx.with_suffix(".json").read_text())
    assert {k: v for k, v in after.items() if k != "intervals"} == before
    cal = after["intervals"]["calibration"]
    assert sorted(cal["trials"]) == sorted((*split.validation, *split.test))
    assert not set(cal["trials"]) & set(split.train)
    # The same numbers as intervals.calibrate on the model's own row-by-row errors.
    model = HistoryOnnxModel(onnx)
    want = calibrate(history_errors(model, data.subset([*split.validation, *split.test])),
                     joint_scales(history_errors(model, data.subset(split.train))))
    assert after["intervals"]["radius_mm"] == want["radius_mm"] == block["radius_mm"]
    radii = radii_of(after)
    assert radii is not None and all(r is not None and r > 0 for r in radii)


def test_the_errors_are_the_rows_fed_in_order_from_no_history(tcn: Any) -> None:
    path, data, _ = tcn
    model = HistoryOnnxModel(path)
    trial = data.trials[0]
    errors = history_errors(model, [trial])
    pred = model.predict_sequence(trial.inputs)
    col = errors.errors[:, trial.section - 1]
    np.testing.assert_allclose(col, np.linalg.norm(targets_of([trial], "fast") - pred, axis=1))
    others = np.delete(errors.errors, trial.section - 1, axis=1)
    assert np.all(np.isnan(others))  # a one-joint model scores its section's joint only


def test_the_estimator_carries_the_history_models_radius(calibrated: Any) -> None:
    onnx, block = calibrated
    est = Estimator([onnx.parent], active="tcn")
    got = est.predict(520.0, 530.0, 45.0, 47.0, section=4)
    assert [(j.n, j.r90_mm) for j in got.joints] == [(4, block["radius_mm"][3])]


def test_coverage_is_reported_on_trials_not_calibrated_on_with_row_classes(
        tcn: Any, calibrated: Any) -> None:
    _, data, split = tcn
    onnx, _ = calibrated
    report = coverage_report(onnx, data)
    cov = report["models"][0]["coverage"]
    assert cov["total"]["n_trials"] == len(split.train)  # the calibration trials left out
    assert 0.0 <= cov["total"]["coverage"] <= 1.0
    assert cov["by_class"]["all"]["coverage"] == cov["total"]["coverage"]
    assert "straighten" in cov["by_class"] and "bend" in cov["by_class"]
    table = classes_markdown(report)
    assert "| tcn | every row |" in table and "straightening rows" in table


def test_a_campaign_without_its_held_out_trials_is_refused(tcn: Any, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    path, data, split = tcn
    without = dataclasses.replace(
        data, trials=tuple(t for t in data.trials if t.name != split.test[0]))
    sidecar = json.loads(path.with_suffix(".json").read_text())
    with pytest.raises(ValueError, match=split.test[0]):
        held_out_trials(sidecar, without)
    # The CLI: a clear message and exit 1, the sidecar untouched.
    folder = tmp_path / "m"
    folder.mkdir()
    for suffix in (".onnx", ".json"):
        shutil.copy(path.with_suffix(suffix), folder / f"tcn{suffix}")
    other = tmp_path / "none.zip"
    assert main(["calibrate", "--model", str(folder / "tcn.onnx"), "--data", str(other)]) == 1
    assert "cdmsense history intervals:" in capsys.readouterr().err
    assert "intervals" not in json.loads((folder / "tcn.json").read_text())
