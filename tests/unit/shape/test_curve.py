"""The shape curve: scipy's clamped/natural spline, from the base along +x, through the joints."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from cdmsense.shape.curve import shape_curve

C_SHAPE = [(17.6, 0.5), (37.0, 2.5), (56.0, 7.0), (74.0, 14.0), (91.0, 24.0)]


def scipy_reference(joints: list[tuple[float, float]], per: int) -> tuple[np.ndarray, float]:
    knots = np.vstack(([0.0, 0.0], joints))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(knots, axis=0).T))))
    spline = CubicSpline(s, knots, axis=0, bc_type=((1, [1.0, 0.0]), (2, [0.0, 0.0])))
    fine = np.concatenate([np.linspace(s[i], s[i + 1], per, endpoint=False)
                           for i in range(len(joints))] + [[s[-1]]])
    dx, dy = spline(s[-1], 1)
    return spline(fine), math.degrees(math.atan2(dy, dx))


@pytest.mark.parametrize("joints", [C_SHAPE, C_SHAPE[:1], C_SHAPE[:2],
                                    [(x, -y) for x, y in C_SHAPE]])
def test_matches_scipy_clamped_natural_spline(joints: list[tuple[float, float]]) -> None:
    curve, tip = shape_curve(joints, points_per_segment=8, ndigits=12)
    ref, ref_tip = scipy_reference(joints, 8)
    assert np.abs(np.array(curve) - ref).max() < 1e-9
    assert tip == pytest.approx(ref_tip, abs=1e-9)


def test_starts_at_the_base_along_x_and_ends_on_the_last_joint() -> None:
    curve, tip = shape_curve(C_SHAPE)
    assert curve[0] == [0.0, 0.0]
    assert curve[-1] == [91.0, 24.0]
    # Tangent at the base along +x: the first points hug the axis.
    assert abs(curve[1][1]) < 0.05 * curve[1][0]
    assert 0 < tip < 90
    assert len(curve) == 5 * 8 + 1


def test_no_joints_is_the_base_alone() -> None:
    assert shape_curve([]) == ([[0.0, 0.0]], 0.0)


def test_straight_cdm_is_straight() -> None:
    curve, tip = shape_curve([(20.0 * k, 0.0) for k in range(1, 6)])
    assert all(abs(y) < 1e-9 for _, y in curve)
    assert tip == pytest.approx(0.0, abs=1e-9)


def test_coincident_joints_do_not_break_it() -> None:
    curve, tip = shape_curve([(20.0, 1.0), (20.0, 1.0), (40.0, 4.0)])
    assert curve[-1] == [40.0, 4.0]
    assert math.isfinite(tip)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 120), st.floats(-100, 100)), min_size=0, max_size=5))
def test_always_finite(joints: list[tuple[float, float]]) -> None:
    curve, tip = shape_curve(joints)
    assert all(math.isfinite(v) for p in curve for v in p)
    assert math.isfinite(tip)
    assert -180.0 <= tip <= 180.0
