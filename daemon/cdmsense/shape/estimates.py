"""The joints an estimator answered for, and the latest estimate per joint."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

# What estimated a joint: the calibration network (others, e.g. "history", may come).
Source = Literal["model", "scan"]  # scan: the scan fusion's whole shape (issue 15)
N_JOINTS = 5


@dataclass(frozen=True, slots=True)
class JointEstimate:
    """One joint's position, when it was estimated (monotonic s) and by what."""

    n: int
    x_mm: float
    y_mm: float
    at_s: float
    source: Source
    s_mm: float | None = None  # arc length of the estimated point along the CDM, when known
    r90_mm: float | None = None  # calibrated 90 % radius around (x, y), when the model has one


def section_at(depth_mm: float, section_depths_mm: Iterable[float]) -> int:
    """The section (1..5) whose depth is nearest to the sensors' insertion depth."""
    depths = list(section_depths_mm)
    return 1 + min(range(len(depths)), key=lambda i: abs(depths[i] - depth_mm))


def usable_joints(joints: Mapping[int, tuple[float, float]]) -> dict[int, tuple[float, float]]:
    """The joints 1..5 with finite positions (a model may answer NaN far from its data)."""
    return {int(n): (float(x), float(y)) for n, (x, y) in joints.items()
            if 1 <= n <= N_JOINTS and math.isfinite(x) and math.isfinite(y)}


def usable_radii(radii: Mapping[int, float]) -> dict[int, float]:
    """The finite, non-negative 90 % radii (mm) of joints 1..5 of a prediction's ``r90_mm``: a
    model without a calibration has none (DESIGN §6: the key is optional)."""
    return {int(n): float(r) for n, r in radii.items()
            if 1 <= n <= N_JOINTS and math.isfinite(r) and r >= 0}


class JointBoard:
    """The latest estimate of each joint: the sliding sensor refreshes one at a time.

    Estimates only (DESIGN §6): the camera's joints are ground truth and never go on the board.
    """

    def __init__(self) -> None:
        self._estimates: dict[int, JointEstimate] = {}

    def update(self, source: Source, joints: Mapping[int, tuple[float, float]], at_s: float,
               arcs_mm: Mapping[int, float] | None = None,
               r90_mm: Mapping[int, float] | None = None) -> None:
        for n, (x, y) in joints.items():
            self._estimates[n] = JointEstimate(n, x, y, at_s, source,
                                               None if arcs_mm is None else arcs_mm.get(n),
                                               None if r90_mm is None else r90_mm.get(n))

    def clear(self) -> None:
        self._estimates.clear()

    def current(self) -> list[JointEstimate]:
        """Every joint with an estimate, in joint order, however old (see ``at_s``)."""
        return [self._estimates[n] for n in range(1, N_JOINTS + 1) if n in self._estimates]
