"""The depth model's fix (issue 15): intervals calibrated on a campaign of their own, one
sample per row, never on a trial the model saw; and the by-trial bootstrap of the quantile
holding its level when trials differ more than rows."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cdmsense.estimator.intervals import radii_of
from cdmsense.training.calibration_campaign import (
    calibrate_on_campaign,
    trial_bootstrap_quantile,
)
from cdmsense.training.dataset import load_dataset
from cdmsense.training.intervals import calibrate, joint_scales
from cdmsense.training.stats import ErrorTable
from cdmsense.training.twin_data import TwinCampaign, generate_campaign


def trials_with_offsets(rng: np.random.Generator, n_trials: int, rows: int) -> ErrorTable:
    """Errors (mm) whose size varies by trial (a log-normal trial factor) and by row."""
    factor = np.exp(rng.normal(0.0, 0.35, n_trials))
    xy = rng.normal(size=(n_trials, rows, 5, 2)) * factor[:, None, None, None]
    errors = np.linalg.norm(xy, axis=3).reshape(-1, 5) * np.arange(1, 6)
    trial = np.repeat(np.arange(n_trials), rows)
    return ErrorTable(errors, trial, np.ones_like(trial), ("bend",) * len(trial),
                      tuple(f"t{i}" for i in range(n_trials)), (1,) * n_trials, 0.0)


def test_with_trials_that_differ_the_bootstrapped_quantile_holds_the_level_more_often() -> None:
    rng = np.random.default_rng(5)
    scales = [1.0, 2.0, 3.0, 4.0, 5.0]
    pooled_ok = boot_ok = 0
    pooled_cov: list[float] = []
    boot_cov: list[float] = []
    draws = 30
    for _ in range(draws):
        cal = trials_with_offsets(rng, 15, 60)
        fresh = trials_with_offsets(rng, 30, 60)
        q_pooled = calibrate(cal, scales)["quantile"]
        q_boot = trial_bootstrap_quantile(cal, scales, 0.9, 0.9, replicates=200)
        assert q_boot >= q_pooled
        pooled_cov.append(float(np.mean(fresh.errors <= q_pooled * np.asarray(scales))))
        boot_cov.append(float(np.mean(fresh.errors <= q_boot * np.asarray(scales))))
        pooled_ok += pooled_cov[-1] >= 0.9
        boot_ok += boot_cov[-1] >= 0.9
    # With 15 trials of differing error the pooled quantile of their rows falls short of 90 %
    # on a fresh campaign, on average and in most draws (rows are not exchangeable across
    # trials); the bootstrapped one sits higher, so far more draws hold 90 %, without
    # over-covering the target band.
    assert float(np.mean(pooled_cov)) < 0.9 < float(np.mean(boot_cov)) <= 0.95
    assert boot_ok >= pooled_ok + 0.25 * draws, (pooled_ok, boot_ok)


pytest.importorskip("torch")


def test_a_model_calibrated_on_a_single_sample_campaign_of_its_own(
        tiny, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    for suffix in (".onnx", ".json"):
        shutil.copy(tiny.onnx_path.with_suffix(suffix), tmp_path / f"tiny{suffix}")
    path = tmp_path / "tiny.onnx"
    own = load_dataset(tiny.dataset.path)
    with pytest.raises(ValueError, match="own split"):
        calibrate_on_campaign(path, own, own)  # its own trials are not held out
    single = generate_campaign(tmp_path / "cal.zip", seed=77,
                               campaign=TwinCampaign(increment=40, repeats=1,
                                                     samples_per_step=1))
    cal = load_dataset(single)
    block = calibrate_on_campaign(path, own, cal, confidence=0.9)
    assert block["calibration"]["digests"] == [t.digest for t in cal.trials]
    assert block["calibration"]["campaign"]["samples_per_step"] == 1
    assert block["quantile"] >= block["pooled_quantile"]
    # The scale along the body is the training trials' mean error, as make model's others.
    from cdmsense.estimator.model import OnnxModel
    from cdmsense.training.dataset import Split
    from cdmsense.training.intervals import model_errors

    model = OnnxModel(path)
    split = Split.from_dict(model.sidecar.raw["split"])
    assert block["scale_mm"] == [None if s is None else round(s, 5) for s in
                                 joint_scales(model_errors(model, own.subset(split.train)))]
    radii = radii_of(json.loads(path.with_suffix(".json").read_text()))
    assert radii is not None and list(radii) == block["radius_mm"]
