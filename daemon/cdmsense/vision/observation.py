"""What one camera frame says about the markers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class MarkerObservation:
    """Marker positions seen in one frame.

    ``joints_mm`` is (5, 2), tool frame, joint 1 first, or ``None`` when the frame is flagged, and
    then ``flag_reason`` says why. The pixel centroids are kept either way (red in joint order when
    the frame is labelled, in detection order otherwise).
    """

    timestamp_s: float
    frame_seq: int
    joints_mm: FloatArray | None
    flag_reason: str | None
    red_px: FloatArray  # (N, 2)
    blue_px: FloatArray  # (M, 2)
    process_ms: float

    @property
    def ok(self) -> bool:
        return self.joints_mm is not None

    @property
    def red_count(self) -> int:
        return len(self.red_px)

    @property
    def blue_count(self) -> int:
        return len(self.blue_px)


def frozen(array: FloatArray) -> FloatArray:
    """A read-only copy, so an observation shared between tasks cannot be changed."""
    out = np.array(array, dtype=np.float64)
    out.flags.writeable = False
    return out
