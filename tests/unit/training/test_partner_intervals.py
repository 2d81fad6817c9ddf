"""Partner intervals (training.partner_intervals): radii scaled by a partner model's distance
hold their level on campaigns of differing difficulty, where one fixed radius cannot; and the
calibration on the shipped full and depth models writes a rule the daemon reads."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cdmsense.estimator.intervals import partner_of, radii_of
from cdmsense.training.partner_intervals import partner_quantile

MODELS = Path(__file__).resolve().parents[3] / "models"


def campaign(rng: np.random.Generator, difficulty: float, n_trials: int = 30,
             rows: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Errors and partner distances whose size shares each trial's factor (a trial that is
    hard for one network is one both disagree on), times the campaign's ``difficulty``."""
    factor = difficulty * np.exp(rng.normal(0.0, 0.4, n_trials))
    f = np.repeat(factor, rows)[:, None]
    scale = np.arange(1.0, 6.0)[None, :]
    distance = f * scale * np.abs(rng.normal(1.0, 0.3, (n_trials * rows, 5)))
    error = f * scale * np.abs(rng.normal(0.0, 1.0, (n_trials * rows, 5)))
    return error, distance


def test_partner_radii_hold_the_level_on_easy_and_hard_campaigns_a_fixed_radius_cannot() -> None:
    rng = np.random.default_rng(3)
    floor = np.full(5, 0.01)
    cal_e, cal_d = campaign(rng, 1.0)
    q = partner_quantile(cal_e, cal_d, floor)
    fixed = np.quantile(cal_e / np.arange(1.0, 6.0), 0.9) * np.arange(1.0, 6.0)
    for difficulty in (0.6, 1.0, 1.7):
        e, d = campaign(rng, difficulty)
        partner_cov = float(np.mean(e <= q * (floor + d)))
        fixed_cov = float(np.mean(e <= fixed))
        assert 0.87 <= partner_cov <= 0.93, (difficulty, partner_cov)
        if difficulty != 1.0:
            assert not 0.85 <= fixed_cov <= 0.95, (difficulty, fixed_cov)


def test_the_quantile_is_each_joints_conformal_rank_or_one_pooled_rank() -> None:
    rng = np.random.default_rng(1)
    errors = rng.exponential(1.0, (40, 5)) * np.arange(1.0, 6.0)
    distances = np.ones_like(errors)
    rank = int(np.ceil((40 + 1) * 0.9)) - 1
    q = partner_quantile(errors, distances, np.zeros(5))
    assert list(q) == [np.sort(errors[:, k])[rank] for k in range(5)]
    pooled = partner_quantile(errors, distances, np.zeros(5), pooled=True)
    assert list(pooled) == [np.sort(errors.reshape(-1))[int(np.ceil(201 * 0.9)) - 1]] * 5


pytest.importorskip("torch")


def test_calibrating_the_shipped_pair_writes_a_rule_the_daemon_reads(tmp_path: Path) -> None:
    from cdmsense.training.dataset import load_dataset
    from cdmsense.training.partner_intervals import calibrate_partner, check
    from cdmsense.training.twin_data import TwinCampaign, generate_campaign

    for name in ("full", "depth"):
        for suffix in (".onnx", ".json"):
            shutil.copy(MODELS / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    small = TwinCampaign(sections=(2, 4), repeats=1, increment=60, samples_per_step=1)
    cal = load_dataset(generate_campaign(tmp_path / "cal.zip", seed=91, campaign=small))
    rule = calibrate_partner(tmp_path / "full.onnx", tmp_path / "depth.onnx", cal)
    sidecar = json.loads((tmp_path / "full.json").read_text())
    read = partner_of(sidecar)
    assert read is not None and read.model == "depth"
    assert list(read.quantile) == rule["quantile"] and len(rule["quantile"]) == 5
    assert read.onnx_sha256 == json.loads((MODELS / "depth.json").read_text())["onnx_sha256"]
    assert rule["calibration"]["digests"] == [t.digest for t in cal.trials]
    # the fixed radii stay (the daemon's fallback), and the ONNX file is untouched
    assert radii_of(sidecar) == radii_of(json.loads((MODELS / "full.json").read_text()))
    assert (tmp_path / "full.onnx").read_bytes() == (MODELS / "full.onnx").read_bytes()
    fresh = generate_campaign(tmp_path / "fresh.zip", seed=92, campaign=small)
    report = check([tmp_path / "full.onnx"], [("fresh", fresh)])
    scored = report["models"][0]["sets"][0]
    assert scored["trials"] == len(load_dataset(fresh).trials)
    assert 0.0 < scored["partner"]["total"]["coverage"] <= 1.0
    with pytest.raises(ValueError, match="calibrated the intervals"):
        check([tmp_path / "full.onnx"], [("cal", tmp_path / "cal.zip")])


def test_recalibrating_the_fixed_radii_keeps_the_partner_rule(tmp_path: Path) -> None:
    from cdmsense.training.intervals import write_intervals

    for suffix in (".onnx", ".json"):
        shutil.copy(MODELS / f"full{suffix}", tmp_path / f"full{suffix}")
    shipped = json.loads((MODELS / "full.json").read_text())["intervals"]
    fixed = {k: v for k, v in shipped.items() if k != "partner"}
    write_intervals(tmp_path / "full.onnx", {**fixed, "radius_mm": [1.0] * 5})
    block = json.loads((tmp_path / "full.json").read_text())["intervals"]
    assert block["radius_mm"] == [1.0] * 5 and block["partner"] == shipped["partner"]
