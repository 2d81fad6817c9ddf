"""Marker segmentation and sub-pixel centroids on rendered frames with known truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from cdmsense.sim.camera_render import (
    CameraRenderer,
    CameraScene,
    RenderedFrame,
    RenderOptions,
    synthetic_c_shape,
)
from cdmsense.vision.config import HsvRange, MarkerDetectionConfig
from cdmsense.vision.markers import MarkerDetection, MarkerDetector, hsv_mask

Frames = list[tuple[CameraScene, RenderedFrame]]


def _centroid_errors_px(detector: MarkerDetector, frames: Frames) -> np.ndarray:
    errors = []
    for _, frame in frames:
        found = detector.detect(frame.image)
        assert len(found.red) == 5 and len(found.blue) == 2
        for points, truth in (
            (MarkerDetection.points(found.red), frame.joints_px),
            (MarkerDetection.points(found.blue), frame.base_markers_px),
        ):
            distance = np.linalg.norm(points[:, None] - truth[None], axis=2)
            errors.extend(distance.min(axis=0))
    return np.asarray(errors)


def test_centroid_error_mean_below_five_hundredths_of_a_pixel(bend_frames: Frames) -> None:
    errors = _centroid_errors_px(MarkerDetector(), bend_frames)
    assert len(errors) == 7 * len(bend_frames)
    assert errors.mean() <= 0.05
    assert errors.max() <= 0.1


def test_plain_contour_moments_are_sub_pixel_too(bend_frames: Frames) -> None:
    errors = _centroid_errors_px(
        MarkerDetector(MarkerDetectionConfig(centroid="contour")), bend_frames
    )
    assert errors.mean() <= 0.1
    assert errors.max() <= 0.25


def test_coarse_to_fine_finds_the_same_blobs_as_the_full_frame(bend_frames: Frames) -> None:
    detector = MarkerDetector()
    for _, frame in bend_frames[::4]:
        fast, full = detector.detect(frame.image), detector.detect_full_frame(frame.image)
        for a, b in ((fast.red, full.red), (fast.blue, full.blue)):
            pa, pb = MarkerDetection.points(a), MarkerDetection.points(b)
            assert len(pa) == len(pb)
            assert np.linalg.norm(pa[:, None] - pb[None], axis=2).min(axis=1).max() < 1e-9


def test_red_hue_range_wraps_through_zero() -> None:
    hsv = np.array([[[175, 200, 200], [4, 200, 200], [90, 200, 200], [0, 30, 200]]], np.uint8)
    mask = hsv_mask(hsv, MarkerDetectionConfig().red)
    assert mask[0].tolist() == [255, 255, 0, 0]


def test_thresholds_are_validated() -> None:
    with pytest.raises(ValidationError):
        HsvRange(hue_min=10, hue_max=20, saturation_min=200, saturation_max=100, value_min=0)
    with pytest.raises(ValidationError):
        MarkerDetectionConfig.model_validate({"red": {"hue_min": 0}, "bogus": 1})
    with pytest.raises(ValidationError):
        MarkerDetectionConfig(min_area_px=500, max_area_px=100)


def test_a_small_red_speck_is_not_a_marker(bent_frame: tuple[CameraScene, RenderedFrame]) -> None:
    _, frame = bent_frame
    image = frame.image.copy()
    image[200:205, 1700:1705] = (30, 30, 200)  # 25 px², below min_area_px
    assert len(MarkerDetector().detect(image).red) == 5


def test_motion_blur_smears_markers_without_moving_their_centroids() -> None:
    blurred = CameraRenderer(seed=8, options=RenderOptions(motion_blur_px=12, motion_blur_deg=30))
    frame = blurred.render(synthetic_c_shape(-35.0))
    found = MarkerDetector().detect(frame.image)
    points = MarkerDetection.points(found.red)
    assert len(points) == 5
    errors = np.linalg.norm(points[:, None] - frame.joints_px[None], axis=2).min(axis=0)
    assert errors.max() < 0.1
    sharp = CameraRenderer(seed=8).render(synthetic_c_shape(-35.0))
    assert np.abs(frame.image.astype(int) - sharp.image.astype(int)).max() > 40


def test_weighted_centroid_ignores_the_saturated_green_beside_a_marker() -> None:
    # A red disc on the border between the green background and the grey body, drawn at 8x and
    # area-averaged down, so its centroid is exactly known.
    scale, centre = 8, np.array([100.37, 80.61])
    ys, xs = np.mgrid[0 : 160 * scale, 0 : 200 * scale]
    xs_px, ys_px = (xs + 0.5) / scale - 0.5, (ys + 0.5) / scale - 0.5
    big = np.empty((160 * scale, 200 * scale, 3), np.float32)
    big[:] = (72, 158, 64)
    big[xs_px > centre[0]] = (214, 220, 222)
    big[np.hypot(xs_px - centre[0], ys_px - centre[1]) <= 18.0] = (38, 34, 196)
    image = np.asarray(cv2.resize(big, (200, 160), interpolation=cv2.INTER_AREA).round(), np.uint8)
    found = MarkerDetector(MarkerDetectionConfig(downscale=1)).detect(image)
    assert len(found.red) == 1
    assert np.hypot(found.red[0].x_px - centre[0], found.red[0].y_px - centre[1]) < 0.05
