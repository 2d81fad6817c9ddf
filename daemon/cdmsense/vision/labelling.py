"""Which red marker is which joint: their order along the body, starting at the base."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class JointAssignment:
    order: tuple[int, ...]  # indices into the markers, joint 1 first; empty when flagged
    flag_reason: str | None


def assign_joints(
    markers_tool_mm: FloatArray,
    *,
    expected: int,
    min_spacing_mm: float,
    max_spacing_mm: float,
) -> JointAssignment:
    """Walk from the base origin to the nearest marker, then to the nearest one left, and so on.

    On a C-shaped body the next joint is always the nearest unvisited marker, so the walk is the
    order along the body. A wrong count, or a step that no body could make (a stray blob, an
    occluded joint), flags the frame instead of labelling it wrongly.
    """
    points = np.asarray(markers_tool_mm, dtype=np.float64).reshape(-1, 2)
    if len(points) != expected:
        return JointAssignment((), f"found {len(points)} red markers, expected {expected}")
    left = list(range(len(points)))
    order: list[int] = []
    here = np.zeros(2)
    for joint in range(1, expected + 1):
        distances = np.hypot(*(points[left] - here).T)
        nearest = int(np.argmin(distances))
        step_mm = float(distances[nearest])
        if not min_spacing_mm <= step_mm <= max_spacing_mm:
            start = "the base" if joint == 1 else f"joint {joint - 1}"
            return JointAssignment(
                (),
                f"joint {joint} is {step_mm:.1f} mm from {start}, outside"
                f" {min_spacing_mm:g}..{max_spacing_mm:g} mm",
            )
        index = left.pop(nearest)
        order.append(index)
        here = points[index]
    return JointAssignment(tuple(order), None)
