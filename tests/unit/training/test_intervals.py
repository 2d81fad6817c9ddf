"""Split-conformal joint intervals (cdmsense.training.intervals): the calibration math."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmsense.estimator.intervals import INTERVAL_LEVEL
from cdmsense.training.intervals import calibrate, conformal_radius, coverage, joint_scales
from cdmsense.training.stats import ErrorTable

N_JOINTS = 5


def synthetic_errors(rng: np.random.Generator, trials: int, rows: int = 60,
                     full: bool = True) -> ErrorTable:
    """Errors of trials that each add their own offset (a re-seated sensor) to row noise, the
    joint's scale growing along the body: rows of one trial are not independent."""
    sections = np.arange(trials) % N_JOINTS + 1
    trial = np.repeat(np.arange(trials), rows)
    scale = np.array([0.2, 0.3, 0.5, 0.7, 1.0])
    offset = rng.gamma(2.0, 0.25, size=(trials, N_JOINTS))
    noise = np.abs(rng.normal(size=(trials * rows, N_JOINTS)))
    errors = scale * (offset[trial] + noise)
    if not full:  # one joint per row: the trial's section's
        keep = np.zeros_like(errors, dtype=bool)
        keep[np.arange(len(trial)), sections[trial] - 1] = True
        errors = np.where(keep, errors, np.nan)
    return ErrorTable(errors, trial.astype(np.int64), sections[trial].astype(np.int64),
                      ("bend",) * len(trial), tuple(f"t{i}" for i in range(trials)),
                      tuple(int(s) for s in sections), 0.99)


def test_radius_is_the_conformal_rank() -> None:
    scores = np.arange(1.0, 21.0)  # n = 20: rank ceil(21 * 0.9) = 19
    assert conformal_radius(scores) == 19.0
    assert conformal_radius(np.array([3.0, np.nan, 1.0, 2.0])) == 3.0  # n = 3: the largest
    assert conformal_radius(np.array([np.nan])) is None
    assert conformal_radius(np.arange(1.0, 101.0), 0.5) == 51.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=200))
def test_at_least_the_level_of_the_calibration_scores_are_inside(values: list[float]) -> None:
    scores = np.array(values)
    r = conformal_radius(scores)
    assert r is not None and r in scores
    n = len(scores)
    assert (scores <= r).sum() >= min(n, np.ceil((n + 1) * INTERVAL_LEVEL))


@pytest.mark.parametrize("full", [True, False])
def test_coverage_on_fresh_trials_hits_the_level(full: bool) -> None:
    rng = np.random.default_rng(7)
    scales = joint_scales(synthetic_errors(rng, 200, full=full))  # the "training" trials
    block = calibrate(synthetic_errors(rng, 200, full=full), scales)
    radii = block["radius_mm"]
    assert len(radii) == N_JOINTS and all(r is not None and r > 0 for r in radii)
    assert radii == sorted(radii)  # the scale grows along the body, so do the radii
    fresh = coverage(synthetic_errors(rng, 200, full=full), radii, replicates=400)
    total = fresh["total"]
    assert total["coverage"] == pytest.approx(0.9, abs=0.025)
    lo, hi = total["ci95"]
    assert lo < total["coverage"] < hi and hi - lo < 0.08
    for joint in fresh["joints"]:
        assert joint["coverage"] == pytest.approx(0.9, abs=0.06)
    assert fresh["meets_target"] is True
    assert block["calibration"]["trials_per_joint"] == ([200] * 5 if full else [40] * 5)


def test_pooling_calibrates_a_joint_with_few_trials_of_its_own() -> None:
    # One-joint networks: 4 calibration trials per section. Pooled scaled scores (20 trials)
    # cover fresh trials; and the radii keep the joints' ratio of scales.
    rng = np.random.default_rng(11)
    scales = joint_scales(synthetic_errors(rng, 100, full=False))
    cover = []
    for _ in range(30):
        block = calibrate(synthetic_errors(rng, 20, full=False), scales)
        fresh = coverage(synthetic_errors(rng, 100, full=False), block["radius_mm"],
                         replicates=2)
        cover.append(fresh["total"]["coverage"])
        r = np.array(block["radius_mm"])
        assert r / r[0] == pytest.approx(np.array(scales) / scales[0], rel=1e-3)
    assert np.mean(cover) == pytest.approx(0.9, abs=0.02)


def test_coverage_counts_inside_and_outside() -> None:
    table = synthetic_errors(np.random.default_rng(1), 10)
    none_inside = coverage(table, [0.0] * 5, replicates=50)
    all_inside = coverage(table, [1e9] * 5, replicates=50)
    assert none_inside["total"]["coverage"] == 0.0 and not none_inside["meets_target"]
    assert all_inside["total"]["coverage"] == 1.0 and not all_inside["meets_target"]
    partial = coverage(table, [1e9, None, None, None, None], replicates=50)
    assert partial["joints"][0]["coverage"] == 1.0
    assert partial["joints"][1]["coverage"] is None  # no radius: not scored
    assert partial["total"]["n_rows"] == table.errors.shape[0]


def test_too_narrow_intervals_from_a_too_small_calibration_are_caught() -> None:
    # Calibrated on 5 trials whose draws happened to be small: the check on fresh trials says so.
    rng = np.random.default_rng(3)
    small = synthetic_errors(rng, 200)
    order = np.argsort([np.nanmean(small.errors[small.trial == i]) for i in range(200)])[:5]
    mask = np.isin(small.trial, order)
    block = calibrate(small.where(mask), joint_scales(small))
    fresh = coverage(synthetic_errors(rng, 100), block["radius_mm"], replicates=200)
    assert fresh["total"]["coverage"] < 0.85 and not fresh["meets_target"]


def test_the_coverage_interval_over_trials_holds_the_true_coverage() -> None:
    # The 95 % interval (bootstrap by trial) of 60-trial checks holds the radii's true coverage
    # (from 3000 trials) about 95 % of the time; one over rows would be far too narrow.
    rng = np.random.default_rng(5)
    scales = joint_scales(synthetic_errors(rng, 50))
    radii = calibrate(synthetic_errors(rng, 100), scales)["radius_mm"]
    truth = coverage(synthetic_errors(rng, 3000), radii, replicates=2)["total"]["coverage"]
    held = 0
    for _ in range(40):
        lo, hi = coverage(synthetic_errors(rng, 60), radii, replicates=300)["total"]["ci95"]
        held += lo <= truth <= hi
    assert held >= 32, held


def test_every_shipped_model_carries_the_calibration_its_coverage_report_checked() -> None:
    import json
    from pathlib import Path

    from cdmsense.estimator.intervals import partner_of, radii_of

    models = Path(__file__).resolve().parents[3] / "models"
    report = json.loads((models / "intervals.json").read_text())
    checked = {row["model"]: row["coverage"] for row in report["models"]}
    for name in ("paper", "fast", "full"):
        radii = radii_of(json.loads((models / f"{name}.json").read_text()), name)
        assert radii is not None and all(r is not None and r > 0 for r in radii), name
        rule = partner_of(json.loads((models / f"{name}.json").read_text()), name)
        if rule is None:
            assert checked[name]["radius_mm"] == list(radii), name  # the same calibration
        else:  # radii per row (training.partner_intervals): the same rule was checked
            assert checked[name]["partner"]["quantile"] == list(rule.quantile), name
            assert checked[name]["partner"]["floor_mm"] == list(rule.floor_mm), name
