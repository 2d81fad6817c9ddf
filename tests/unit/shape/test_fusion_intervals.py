"""The scan joints' 90 % intervals (issue 15): the filter's notch covariance propagated to the
joints, times one calibrated factor per joint, and the calibration hitting its level."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cdmsense.shape.fusion import CurvatureFilter, FusionGeometry, ReadingModel, ScanFusion
from cdmsense.training.scan_intervals import joint_scales

GEO = FusionGeometry()


def test_the_joint_sd_is_the_notch_covariance_pushed_through_the_joints_jacobian() -> None:
    filt = CurvatureFilter(GEO)
    rng = np.random.default_rng(3)
    filt.x = np.abs(rng.normal(0.0, 0.03, 2 * GEO.notches))
    sd = filt.joint_sd_mm()
    # Monte Carlo: draw the state from N(x, P) (small P: the map is near-linear), push each
    # draw's signed bend through the joints' positions, compare the joints' spread.
    filt.P *= 0.01
    sd_small = filt.joint_sd_mm()
    n = GEO.notches
    draws = rng.multivariate_normal(filt.x, filt.P, size=4000)
    from cdmsense.shape.fusion import points_at

    pts = np.array([points_at(d[:n] - d[n:], GEO.marker_arcs_mm, GEO) for d in draws])
    spread = np.sqrt(pts.var(axis=0).sum(axis=1))
    np.testing.assert_allclose(sd_small, spread, rtol=0.08)
    # The SD scales with the covariance's square root, and grows from base to tip.
    np.testing.assert_allclose(sd_small, 0.1 * sd, rtol=0.02)
    assert np.all(np.diff(sd) > 0)


def test_a_reading_model_without_a_calibration_gives_no_radius_and_with_one_scales_the_sd(
        tmp_path: Path) -> None:
    plain = ReadingModel(weights={"L": [1.0, 0.0, 0.0, 0.0], "R": [1.0, 0.0, 0.0, 0.0]},
                         var_rad2={"L": 1e-4, "R": 1e-4})
    fusion = ScanFusion(plain, max_steps=1440)
    assert fusion.r90_mm() is None
    scale = [1.5, 1.6, 1.7, 1.8, 1.9]
    model = ReadingModel(weights=plain.weights, var_rad2=plain.var_rad2,
                         intervals={"format": "cdmsense-scan-intervals/1", "scale": scale})
    fusion = ScanFusion(model, max_steps=1440)
    fusion.observe(t_s=0, rl=500, rr=510, el_mm=1.0, er_mm=1.0, ma=700, mb=0)
    fusion.observe(t_s=1, rl=600, rr=510, el_mm=40, er_mm=40, ma=700, mb=0)
    r90 = fusion.r90_mm()
    assert r90 is not None
    np.testing.assert_allclose(r90, np.array(scale) * fusion.filter.joint_sd_mm())
    # A reading sharpens the estimate: the radius shrinks where the sensor read.
    before = r90.copy()
    fusion.observe(t_s=2, rl=650, rr=510, el_mm=60, er_mm=60, ma=700, mb=0)
    after = fusion.r90_mm()
    assert after is not None and after[2] < before[2]
    # It survives a save and a load; a broken block is no calibration, never a crash.
    path = tmp_path / "m.json"
    model.save(path)
    assert ReadingModel.load(path).r90_scale() == scale
    for bad in ([1.0, 2.0], [1.0, 2.0, float("nan"), 1.0, 1.0], [1, 1, 1, 1, -1], "x"):
        raw = json.loads(path.read_text())
        raw["intervals"] = {"scale": bad}
        path.write_text(json.dumps(raw))
        assert ReadingModel.load(path).r90_scale() is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_per_joint_conformal_scale_covers_ninety_percent_of_new_rows(seed: int) -> None:
    """Synthetic errors whose SD the filter gets wrong by a joint-specific factor: the
    calibrated scale puts 90 % of new rows (same law) inside scale × SD, per joint."""
    rng = np.random.default_rng(seed)
    wrong_by = np.array([0.5, 1.0, 2.0, 3.0, 0.8])

    def rows(n: int) -> tuple[np.ndarray, np.ndarray]:
        sd = rng.uniform(0.2, 2.0, (n, 5))  # the filter's SD, varying row by row
        xy = rng.normal(size=(n, 5, 2)) * (wrong_by * sd / np.sqrt(2))[:, :, None]
        return np.linalg.norm(xy, axis=2), sd

    err, sd = rows(4000)
    err[::97, 2] = np.nan  # rows without ground truth are skipped
    scale = joint_scales(err, sd)
    assert all(s is not None for s in scale)
    new_err, new_sd = rows(20000)
    inside = new_err <= new_sd * np.array(scale, dtype=float)
    np.testing.assert_allclose(inside.mean(axis=0), 0.9, atol=0.015)
    # The scale learns the filter's error: the 90 % point of a Rayleigh(1/√2) times it.
    np.testing.assert_allclose(np.array(scale, dtype=float) / wrong_by,
                               np.sqrt(-np.log(0.1)), rtol=0.06)
