"""``cdmsense calibrate-camera``: calibrate from a folder of checkerboard photos."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cdmsense.vision.calibration import (
    CalibrationError,
    CameraCalibration,
    calibrate_images,
    load_images,
    parse_pattern,
)

EXIT_OK = 0
EXIT_FAILED = 1  # the images do not give a calibration (no board found, too few views)
EXIT_USAGE = 2  # bad pattern or square size, missing or empty folder


def calibrate_camera_command(images: Path, pattern: str, square_mm: float, as_json: bool) -> int:
    """Calibrate from every image in ``images``; print a summary (or JSON); return an exit code."""
    try:
        board = parse_pattern(pattern)
        if square_mm <= 0:
            raise CalibrationError(f"--square-mm must be positive, got {square_mm}")
        loaded = load_images(images)
    except CalibrationError as exc:
        return _fail(str(exc), EXIT_USAGE, as_json)
    try:
        result = calibrate_images(loaded, board, square_mm)
    except CalibrationError as exc:
        return _fail(str(exc), EXIT_FAILED, as_json)
    print(result.to_json() if as_json else summary(result, images))
    return EXIT_OK


def summary(result: CameraCalibration, folder: Path) -> str:
    k = result.dist_coeffs
    names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    dist = "  ".join(f"{n}={v:+.5f}" for n, v in zip(names, k, strict=False))
    width, height = result.image_size
    cols, rows = result.pattern
    lines = [
        f"camera calibration from {folder}: {cols}x{rows} inner corners,"
        f" square {result.square_mm:g} mm",
        f"  views used      {result.n_views} of {result.n_views + len(result.rejected)}"
        + (f" (no board in: {', '.join(result.rejected)})" if result.rejected else ""),
        f"  image size      {width} x {height} px",
        f"  RMS reprojection error  {result.rms_px:.4f} px"
        f"  (worst view {max(result.per_view_rms_px):.4f} px)",
        f"  fx = {result.fx_px:.3f} px   fy = {result.fy_px:.3f} px",
        f"  cx = {result.cx_px:.3f} px   cy = {result.cy_px:.3f} px",
        f"  distortion      {dist}",
        f"  scale           {result.px_per_mm:.4f} px/mm (from {result.px_per_mm_view})",
    ]
    return "\n".join(lines)


def _fail(message: str, code: int, as_json: bool) -> int:
    print(f"calibrate-camera: {message}", file=sys.stderr)
    if as_json:
        print(json.dumps({"error": message}))
    return code
