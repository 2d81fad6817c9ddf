"""The shape from joint positions: a smooth curve from the base, and the tip angle.

No I/O, no asyncio. The curve starts at the base ``(0, 0)`` with its tangent along +x (the CDM
is clamped there), passes through the known joints in order, and is a cubic spline in chord
length with a natural (zero-curvature) free end: the same curve as scipy's
``CubicSpline(s, knots, bc_type=((1, [1, 0]), (2, [0, 0])))`` (the tests check it), solved here
with the tridiagonal (Thomas) algorithm in plain Python, because for six knots that costs
~40 µs a frame where scipy's general path costs ~400 µs and a numpy version ~130 µs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

POINTS_PER_SEGMENT = 8

Point = tuple[float, float]


def shape_curve(joints_mm: Iterable[Sequence[float]], points_per_segment: int = POINTS_PER_SEGMENT,
                ndigits: int = 2) -> tuple[list[list[float]], float]:
    """``(curve, tip_deg)`` through ``joints_mm`` (``(x, y)`` mm, base to tip; may be empty).

    ``curve`` is ``[[x, y], ...]`` rounded to ``ndigits``, starting at the base ``[0, 0]`` and
    ending on the last joint; ``tip_deg`` is the tangent angle there, counter-clockwise from +x.
    With no joints the curve is the base point alone and the angle 0.
    """
    knots: list[Point] = [(0.0, 0.0)]
    for p in joints_mm:
        x, y = float(p[0]), float(p[1])
        if math.hypot(x - knots[-1][0], y - knots[-1][1]) > 1e-6:
            knots.append((x, y))  # coincident points would break the chord length
    n = len(knots) - 1
    if n < 1:
        return [[0.0, 0.0]], 0.0
    h = [math.hypot(knots[i + 1][0] - knots[i][0], knots[i + 1][1] - knots[i][1])
         for i in range(n)]
    mx = _second_derivatives([k[0] for k in knots], h, 1.0)
    my = _second_derivatives([k[1] for k in knots], h, 0.0)
    curve: list[list[float]] = []
    for i in range(n):
        hi = h[i]
        x0, y0 = knots[i]
        x1, y1 = knots[i + 1]
        cx0, cx1 = mx[i] * hi * hi / 6.0, mx[i + 1] * hi * hi / 6.0
        cy0, cy1 = my[i] * hi * hi / 6.0, my[i + 1] * hi * hi / 6.0
        for j in range(points_per_segment):
            b = j / points_per_segment
            a = 1.0 - b
            ca, cb = a * a * a - a, b * b * b - b
            curve.append([round(a * x0 + b * x1 + ca * cx0 + cb * cx1, ndigits),
                          round(a * y0 + b * y1 + ca * cy0 + cb * cy1, ndigits)])
    curve.append([round(knots[-1][0], ndigits), round(knots[-1][1], ndigits)])
    hl = h[-1]
    tx = (knots[-1][0] - knots[-2][0]) / hl + hl * (2.0 * mx[-1] + mx[-2]) / 6.0
    ty = (knots[-1][1] - knots[-2][1]) / hl + hl * (2.0 * my[-1] + my[-2]) / 6.0
    return curve, math.degrees(math.atan2(ty, tx))


def _second_derivatives(y: list[float], h: list[float], start_slope: float) -> list[float]:
    """Second derivatives at the knots of one coordinate: clamped start, natural end."""
    n = len(h)
    # Rows 0..n-1 of the tridiagonal system (row n is M_n = 0, the natural end).
    diag = [2.0 * h[0]] + [2.0 * (h[i - 1] + h[i]) for i in range(1, n)]
    upper = h[:]  # upper[i] multiplies M_{i+1}; for i = n-1 that is M_n = 0
    lower = [0.0, *h[:-1]]
    slope = [(y[i + 1] - y[i]) / h[i] for i in range(n)]
    rhs = [6.0 * (slope[0] - start_slope)] + [6.0 * (slope[i] - slope[i - 1])
                                               for i in range(1, n)]
    for i in range(1, n):
        w = lower[i] / diag[i - 1]
        diag[i] -= w * upper[i - 1]
        rhs[i] -= w * rhs[i - 1]
    m = [0.0] * (n + 1)
    m[n - 1] = rhs[n - 1] / diag[n - 1]
    for i in range(n - 2, -1, -1):
        m[i] = (rhs[i] - upper[i] * m[i + 1]) / diag[i]
    return m
