"""From image pixels to the tool frame: undistortion, scale, and the base pair's origin and axes.

The camera looks straight down at the CDM plane, so after undistortion a pixel is a point on that
plane up to one scale, ``px_per_mm`` (the paper's 10.37 px/mm). The *plane frame* is that plane in
millimetres with the camera's axes (X right, Y down in the image). The *tool frame* has its origin
midway between the two blue base markers, x along the straight CDM axis (perpendicular to the
blue pair, towards the body) and y in the bending plane, turned +90 degrees from x as seen from the
camera, so that (x, y, z towards the camera) is right-handed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Intrinsics, distortion and the scale at the CDM plane."""

    camera_matrix: FloatArray  # 3x3
    dist_coeffs: FloatArray  # OpenCV order (k1, k2, p1, p2, k3, ...)
    px_per_mm: float

    @property
    def mm_per_normalised(self) -> float:
        """Distance to the plane in mm: an undistorted ray (x/z, y/z) times this is mm."""
        focal_px = 0.5 * (self.camera_matrix[0, 0] + self.camera_matrix[1, 1])
        return float(focal_px) / self.px_per_mm

    def to_plane_mm(self, points_px: FloatArray) -> FloatArray:
        """Distorted pixels (N, 2) to plane-frame millimetres (N, 2)."""
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)
        normalised = cv2.undistortPoints(
            pts, self.camera_matrix, self.dist_coeffs, criteria=criteria
        )
        return np.asarray(normalised, dtype=np.float64).reshape(-1, 2) * self.mm_per_normalised

    def to_px(self, points_mm: FloatArray) -> FloatArray:
        """Plane-frame millimetres (N, 2) back to distorted pixels (N, 2), for drawing."""
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        rays = np.ones((len(pts), 1, 3))
        rays[:, 0, :2] = pts / self.mm_per_normalised
        zero = np.zeros(3)
        px, _ = cv2.projectPoints(rays, zero, zero, self.camera_matrix, self.dist_coeffs)
        return np.asarray(px, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True, slots=True)
class ToolFrame:
    """A 2-D rigid frame in the plane frame: ``tool = R (plane - origin)``."""

    origin_mm: FloatArray  # (2,) plane frame
    x_axis: FloatArray  # (2,) unit, plane frame
    y_axis: FloatArray  # (2,) unit, plane frame

    @classmethod
    def from_base_markers(cls, base_mm: FloatArray, toward_mm: FloatArray) -> ToolFrame:
        """Origin midway between the blue pair; x perpendicular to it, on ``toward_mm``'s side."""
        a, b = np.asarray(base_mm, dtype=np.float64).reshape(2, 2)
        origin = 0.5 * (a + b)
        across = (b - a) / np.linalg.norm(b - a)
        x_axis = np.array([across[1], -across[0]])
        if float(np.dot(np.asarray(toward_mm, dtype=np.float64) - origin, x_axis)) < 0:
            x_axis = -x_axis
        # y is x turned +90 degrees as seen from the camera: (a, b) -> (b, -a) with image Y down.
        y_axis = np.array([x_axis[1], -x_axis[0]])
        return cls(origin, x_axis, y_axis)

    def to_tool(self, points_mm: FloatArray) -> FloatArray:
        rel = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2) - self.origin_mm
        return np.stack([rel @ self.x_axis, rel @ self.y_axis], axis=1)

    def to_plane(self, points_tool_mm: FloatArray) -> FloatArray:
        pts = np.asarray(points_tool_mm, dtype=np.float64).reshape(-1, 2)
        return self.origin_mm + pts[:, :1] * self.x_axis + pts[:, 1:] * self.y_axis
