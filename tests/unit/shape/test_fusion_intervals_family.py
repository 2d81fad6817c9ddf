"""The scan radius across shape families (issue 15): the uneven bend, the phase, one formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdmsense.shape.fusion import ReadingModel, ScanFusion
from cdmsense.shape.fusion_intervals import ScanIntervals, candidate_radii, uneven_bend_rad

SCALE = [1.5, 1.2, 1.0, 0.9, 0.8]
AFTER = [0.6, 0.5, 0.4, 0.3, 0.3]


def test_an_even_c_is_not_uneven_an_uneven_c_half_its_halves_gap_an_s_its_halves_mean() -> None:
    even = np.full(26, 0.03)
    assert uneven_bend_rad(even) == pytest.approx(0.0, abs=1e-12)
    assert uneven_bend_rad(-even) == pytest.approx(0.0, abs=1e-12)
    uneven = np.concatenate([np.full(13, 0.01), np.full(13, 0.05)])  # halves 0.13 and 0.65 rad
    assert uneven_bend_rad(uneven) == pytest.approx((0.65 - 0.13) / 2)
    s_shape = np.concatenate([np.full(13, -0.02), np.full(13, 0.03)])  # halves -0.26, +0.39
    assert uneven_bend_rad(s_shape) == pytest.approx((0.26 + 0.39) / 2)
    # A direction, a mirror or the order of the halves does not matter; straight is 0.
    for profile in (uneven, s_shape):
        assert uneven_bend_rad(-profile) == pytest.approx(uneven_bend_rad(profile))
        assert uneven_bend_rad(profile[::-1]) == pytest.approx(uneven_bend_rad(profile))
    assert uneven_bend_rad(np.zeros(26)) == 0.0


def test_an_old_block_is_the_covariance_alone_and_a_broken_radius_falls_back_to_it() -> None:
    sd = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
    old = ScanIntervals.parse({"scale": SCALE})
    assert old is not None and old.uneven_scale_rad is None and old.scale_whole_body is None
    np.testing.assert_allclose(old.radius_mm(sd, 0.3, 86.0), np.array(SCALE) * sd)
    for broken in ("x", {}, {"scale": [1.0, 2.0]}, {"scale": [1, 1, float("nan"), 1, 1]}):
        got = ScanIntervals.parse({"scale": SCALE, "radius": broken})
        assert got is not None
        np.testing.assert_allclose(got.radius_mm(sd, 0.3, 86.0), np.array(SCALE) * sd)
    # A sound radius with a broken optional key drops that key alone.
    rule = [2 * v for v in SCALE]
    for partial in ({"uneven_scale_rad": float("nan")}, {"uneven_scale_rad": -1},
                    {"uneven_scale_rad": True}, {"scale_whole_body": [1.0, 2.0]},
                    {"scale_whole_body": AFTER},  # without its depth: no phase split
                    {"scale_whole_body": AFTER, "whole_body_depth_mm": "deep"}):
        got = ScanIntervals.parse({"scale": SCALE, "radius": {"scale": rule, **partial}})
        assert got is not None
        np.testing.assert_allclose(got.radius_mm(sd, 0.3, 86.0), np.array(rule) * sd)
    for no in (None, {}, {"scale": "x"}, {"scale": [1, 2, 3, 4, -1]},
               {"radius": {"scale": SCALE}}):
        assert ScanIntervals.parse(no) is None


def test_the_radius_inflates_with_the_uneven_bend_and_takes_the_phase_scale_once_read() -> None:
    iv = ScanIntervals.parse({"scale": [9.0] * 5, "radius": {
        "scale": SCALE, "scale_whole_body": AFTER, "uneven_scale_rad": 0.05,
        "whole_body_depth_mm": 82.0}})
    assert iv is not None
    sd = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
    np.testing.assert_allclose(iv.radius_mm(sd, 0.0, 40.0), np.array(SCALE) * sd)
    np.testing.assert_allclose(iv.radius_mm(sd, 0.1, 40.0), np.array(SCALE) * sd * 3.0)
    np.testing.assert_allclose(iv.radius_mm(sd, 0.1, 82.0), np.array(AFTER) * sd * 3.0)
    np.testing.assert_allclose(iv.radius_mm(sd, -1.0, 81.9), np.array(SCALE) * sd)
    rows = candidate_radii(SCALE, AFTER, 0.05, 82.0, np.vstack([sd, sd]), np.array([0.0, 0.1]),
                           np.array([10.0, 85.0]))
    np.testing.assert_allclose(rows, [np.array(SCALE) * sd, np.array(AFTER) * sd * 3.0])


def _model(intervals: dict[str, object] | None) -> ReadingModel:
    return ReadingModel(weights={"L": [8.0, 0.0, 0.0, 0.0], "R": [8.0, 0.0, 0.0, 0.0]},
                        var_rad2={"L": 1e-4, "R": 1e-4}, intervals=intervals)


def test_the_fusion_streams_the_formula_and_its_phase_restarts_when_the_bend_changes() -> None:
    block = {"scale": [9.0] * 5, "radius": {"scale": SCALE, "scale_whole_body": AFTER,
                                            "uneven_scale_rad": 0.05,
                                            "whole_body_depth_mm": 82.0}}
    fusion = ScanFusion(_model(block), max_steps=1440)
    iv = ScanIntervals.parse(block)
    assert iv is not None

    def stop(depth: float, rl: float, ma: int) -> None:
        fusion.observe(t_s=0, rl=rl, rr=500, el_mm=depth, er_mm=depth, ma=ma, mb=0)
        got = fusion.r90_mm()
        assert got is not None
        np.testing.assert_allclose(got, iv.radius_mm(fusion.filter.joint_sd_mm(),
                                                     fusion.filter.uneven_bend_rad(),
                                                     fusion.deepest_mm))

    for depth, rl in ((1.0, 500), (30.0, 540), (60.0, 600), (86.0, 650)):
        stop(depth, rl, 700)
    assert fusion.deepest_mm == 86.0 and iv.whole_body_read(fusion.deepest_mm)
    stop(50.0, 610, 700)  # on the way back: still read at this bend
    assert fusion.deepest_mm == 86.0
    stop(50.0, 620, 900)  # the tendon moved: a new bend, not read yet
    assert fusion.deepest_mm == 50.0 and not iv.whole_body_read(fusion.deepest_mm)
    fusion.reset()
    assert fusion.deepest_mm == 0.0
    # A reading model without the new keys streams scale × SD, as before.
    plain = ScanFusion(_model({"scale": SCALE}), max_steps=1440)
    plain.observe(t_s=0, rl=500, rr=500, el_mm=1.0, er_mm=1.0, ma=700, mb=0)
    plain.observe(t_s=1, rl=600, rr=500, el_mm=86.0, er_mm=86.0, ma=700, mb=0)
    got = plain.r90_mm()
    assert got is not None and math.isfinite(float(got.sum()))
    np.testing.assert_allclose(got, np.array(SCALE) * plain.filter.joint_sd_mm())
