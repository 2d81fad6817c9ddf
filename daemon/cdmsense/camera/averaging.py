"""Averaging joint positions over several frames, keeping their spread."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class JointsObservation(Protocol):
    """What the camera task needs from an observation (the vision pipeline's satisfies it)."""

    @property
    def timestamp_s(self) -> float: ...

    @property
    def frame_seq(self) -> int: ...

    @property
    def joints_mm(self) -> FloatArray | None: ...

    @property
    def flag_reason(self) -> str | None: ...


@dataclass(frozen=True, slots=True)
class JointsAverage:
    """Mean joint positions over ``count`` good frames, with their standard deviation.

    ``joints_mm`` and ``std_mm`` are (5, 2) in the tool frame, or ``None`` when no frame was good.
    ``flagged`` counts the frames that were seen but flagged, ``flag_reasons`` says why.
    """

    joints_mm: FloatArray | None
    std_mm: FloatArray | None
    count: int
    requested: int
    flagged: int
    flag_reasons: tuple[str, ...]
    first_timestamp_s: float | None
    last_timestamp_s: float | None

    @property
    def complete(self) -> bool:
        return self.count >= self.requested


def average_joints(
    observations: Sequence[JointsObservation], requested: int | None = None
) -> JointsAverage:
    good = [o for o in observations if o.joints_mm is not None]
    flagged = [o for o in observations if o.joints_mm is None]
    reasons = tuple(dict.fromkeys(o.flag_reason or "flagged" for o in flagged))
    times = [o.timestamp_s for o in observations]
    if good:
        stack = np.stack([np.asarray(o.joints_mm, dtype=np.float64) for o in good])
        mean, std = stack.mean(axis=0), stack.std(axis=0)
    else:
        mean = std = None
    return JointsAverage(
        joints_mm=mean,
        std_mm=std,
        count=len(good),
        requested=len(good) if requested is None else requested,
        flagged=len(flagged),
        flag_reasons=reasons,
        first_timestamp_s=min(times) if times else None,
        last_timestamp_s=max(times) if times else None,
    )
