"""The shape from joint estimates (DESIGN §5): the base plus the joints, joined smoothly.

A cubic spline through the base (0, 0) and the joints, parametrised by chord length, with its
tangent at the base along +x (the CDM leaves its base straight) and a natural end at the tip.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline

FloatArray = npt.NDArray[np.float64]


def smooth_curve(joints_mm: FloatArray, points: int = 64) -> FloatArray:
    """``(points, 2)`` mm along the curve from the base through the ``(k, 2)`` joints."""
    pts = np.vstack([[0.0, 0.0], np.asarray(joints_mm, dtype=np.float64).reshape(-1, 2)])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    pts = pts[keep]
    if len(pts) < 2:
        return np.repeat(pts[:1], points, axis=0)
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    spline = CubicSpline(t, pts, bc_type=((1, np.array([1.0, 0.0])), (2, np.zeros(2))))
    out: FloatArray = spline(np.linspace(0.0, t[-1], points))
    return out
