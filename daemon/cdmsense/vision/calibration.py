"""Checkerboard calibration: sub-pixel corners, intrinsics and distortion, RMS error, px/mm.

The scale at the CDM plane (``px_per_mm``) comes from the view whose board faces the camera most
squarely, which is the board laid flat on the CDM plane in the rig's procedure: the mean distance
between neighbouring undistorted corners, in pixels, over the square size.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cdmsense.vision.tool_frame import CameraModel

FloatArray = NDArray[np.float64]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MIN_VIEWS = 3


class CalibrationError(ValueError):
    """The images cannot give a calibration (none, no board found, too few views)."""


def parse_pattern(text: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners per row and per column."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise CalibrationError(f"pattern {text!r} is not COLSxROWS, e.g. 9x6") from None
    if cols < 2 or rows < 2:
        raise CalibrationError(f"pattern {text!r} needs at least 2x2 inner corners")
    return cols, rows


@dataclass(frozen=True, slots=True)
class BoardView:
    name: str
    corners_px: NDArray[np.float32]  # (cols*rows, 1, 2), OpenCV's order


def find_board(image: NDArray[np.uint8], pattern: tuple[int, int]) -> NDArray[np.float32] | None:
    """Inner corners refined to sub-pixel with ``cornerSubPix``, or ``None`` without a board."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not found or corners is None:
        return None
    corners = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)  # OpenCV 5 drops the 1
    # The search window must stay inside one square: 40 % of the corner spacing, 3..11 px.
    spacing_px = float(np.min(np.linalg.norm(np.diff(corners[: pattern[0], 0], axis=0), axis=1)))
    half = int(min(11, max(3, math.floor(0.4 * spacing_px))))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    refined = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)
    return np.asarray(refined, dtype=np.float32).reshape(-1, 1, 2)


@dataclass(frozen=True, slots=True)
class CameraCalibration:
    """The result of one calibration; JSON round-trips through :meth:`to_dict`/:meth:`from_dict`."""

    camera_matrix: FloatArray
    dist_coeffs: FloatArray
    rms_px: float
    px_per_mm: float
    image_size: tuple[int, int]  # (width, height)
    n_views: int
    timestamp: str  # ISO 8601, UTC
    pattern: tuple[int, int]
    square_mm: float
    per_view_rms_px: tuple[float, ...]
    views: tuple[str, ...]
    rejected: tuple[str, ...]  # images without a detectable board
    px_per_mm_view: str

    @property
    def fx_px(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy_px(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx_px(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy_px(self) -> float:
        return float(self.camera_matrix[1, 2])

    def camera_model(self) -> CameraModel:
        return CameraModel(self.camera_matrix, self.dist_coeffs, self.px_per_mm)

    def to_dict(self) -> dict[str, Any]:
        return {
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.ravel().tolist(),
            "rms_px": self.rms_px,
            "px_per_mm": self.px_per_mm,
            "image_size": list(self.image_size),
            "n_views": self.n_views,
            "timestamp": self.timestamp,
            "pattern": list(self.pattern),
            "square_mm": self.square_mm,
            "per_view_rms_px": list(self.per_view_rms_px),
            "views": list(self.views),
            "rejected": list(self.rejected),
            "px_per_mm_view": self.px_per_mm_view,
            "fx_px": self.fx_px,
            "fy_px": self.fy_px,
            "cx_px": self.cx_px,
            "cy_px": self.cy_px,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraCalibration:
        width, height = data["image_size"]
        cols, rows = data["pattern"]
        return cls(
            camera_matrix=np.array(data["camera_matrix"], dtype=np.float64).reshape(3, 3),
            dist_coeffs=np.array(data["dist_coeffs"], dtype=np.float64),
            rms_px=float(data["rms_px"]),
            px_per_mm=float(data["px_per_mm"]),
            image_size=(int(width), int(height)),
            n_views=int(data["n_views"]),
            timestamp=str(data["timestamp"]),
            pattern=(int(cols), int(rows)),
            square_mm=float(data["square_mm"]),
            per_view_rms_px=tuple(float(v) for v in data["per_view_rms_px"]),
            views=tuple(str(v) for v in data["views"]),
            rejected=tuple(str(v) for v in data["rejected"]),
            px_per_mm_view=str(data["px_per_mm_view"]),
        )


def load_images(folder: Path) -> list[tuple[str, NDArray[np.uint8]]]:
    """Every readable image in ``folder`` (not recursive), sorted by name."""
    if not folder.is_dir():
        raise CalibrationError(f"{folder} is not a folder")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        suffixes = ", ".join(IMAGE_SUFFIXES)
        raise CalibrationError(f"no images ({suffixes}) in {folder}")
    images = []
    for path in paths:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise CalibrationError(f"cannot read {path} as an image")
        images.append((path.name, np.asarray(image, dtype=np.uint8)))
    return images


def calibrate_images(
    images: Sequence[tuple[str, NDArray[np.uint8]]],
    pattern: tuple[int, int],
    square_mm: float,
) -> CameraCalibration:
    """Find the board in every image and calibrate from the views where it was found."""
    if not images:
        raise CalibrationError("no images to calibrate from")
    if square_mm <= 0:
        raise CalibrationError(f"square size must be positive, got {square_mm}")
    sizes = {(img.shape[1], img.shape[0]) for _, img in images}
    if len(sizes) != 1:
        raise CalibrationError(f"images differ in size: {sorted(sizes)}")
    views, rejected = [], []
    for name, image in images:
        corners = find_board(image, pattern)
        if corners is None:
            rejected.append(name)
        else:
            views.append(BoardView(name, corners))
    if len(views) < MIN_VIEWS:
        cols, rows = pattern
        raise CalibrationError(
            f"a {cols}x{rows} board was found in {len(views)} of {len(images)} images;"
            f" at least {MIN_VIEWS} views are needed"
        )
    return calibrate_views(views, pattern, square_mm, sizes.pop(), rejected=tuple(rejected))


def calibrate_views(
    views: Sequence[BoardView],
    pattern: tuple[int, int],
    square_mm: float,
    image_size: tuple[int, int],
    *,
    rejected: tuple[str, ...] = (),
) -> CameraCalibration:
    cols, rows = pattern
    grid = np.zeros((cols * rows, 3), dtype=np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    object_points = [grid] * len(views)
    image_points = [v.corners_px for v in views]
    rms, matrix, dist, rvecs, tvecs = cv2.calibrateCamera(
        object_points, image_points, image_size, None, None
    )
    camera_matrix = np.asarray(matrix, dtype=np.float64)
    dist_coeffs = np.asarray(dist, dtype=np.float64).ravel()
    per_view = []
    for view, rvec, tvec in zip(views, rvecs, tvecs, strict=True):
        projected, _ = cv2.projectPoints(grid, rvec, tvec, camera_matrix, dist_coeffs)
        residual = np.asarray(projected).reshape(-1, 2) - view.corners_px.reshape(-1, 2)
        per_view.append(float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))))
    # The most frontal view: the board normal (third rotation column) closest to the optical axis.
    tilts = [abs(float(cv2.Rodrigues(r)[0][2, 2])) for r in rvecs]
    reference = int(np.argmax(tilts))
    px_per_mm = (
        _corner_spacing_px(views[reference], pattern, camera_matrix, dist_coeffs) / square_mm
    )
    return CameraCalibration(
        camera_matrix=camera_matrix,
        dist_coeffs=dist_coeffs,
        rms_px=float(rms),
        px_per_mm=px_per_mm,
        image_size=image_size,
        n_views=len(views),
        timestamp=datetime.now(UTC).isoformat(timespec="seconds"),
        pattern=pattern,
        square_mm=float(square_mm),
        per_view_rms_px=tuple(per_view),
        views=tuple(v.name for v in views),
        rejected=rejected,
        px_per_mm_view=views[reference].name,
    )


def _corner_spacing_px(
    view: BoardView, pattern: tuple[int, int], camera_matrix: FloatArray, dist_coeffs: FloatArray
) -> float:
    """Mean distance between neighbouring corners after undistortion, in (isotropic) pixels."""
    cols, rows = pattern
    normalised = cv2.undistortPoints(view.corners_px.astype(np.float64), camera_matrix, dist_coeffs)
    focal_px = 0.5 * (camera_matrix[0, 0] + camera_matrix[1, 1])
    grid = np.asarray(normalised, dtype=np.float64).reshape(rows, cols, 2) * focal_px
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    across = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    return float(np.concatenate([along.ravel(), across.ravel()]).mean())
