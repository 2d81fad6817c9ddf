"""The twin's camera renderer: seeded, the rig's geometry, truth where it says."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from cdmsense.sim.camera_render import (
    CDM_LENGTH_MM,
    CameraRenderer,
    CameraScene,
    RenderedFrame,
    RenderOptions,
    RigAppearance,
    synthetic_c_shape,
)


def test_frames_are_1080p_bgr_at_the_papers_scale(renderer: CameraRenderer) -> None:
    frame = renderer.render(synthetic_c_shape(0.0))
    assert frame.image.shape == (1080, 1920, 3)
    assert frame.image.dtype == np.uint8
    assert math.isclose(renderer.px_per_mm, 10.37, rel_tol=1e-3)


def test_same_seed_same_frame_other_seed_other_noise() -> None:
    scene = synthetic_c_shape(30.0)
    a = CameraRenderer(seed=5).render(scene).image
    b = CameraRenderer(seed=5).render(scene).image
    c = CameraRenderer(seed=6).render(scene).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_background_is_green_markers_red_base_pair_blue(
    bent_frame: tuple[CameraScene, RenderedFrame],
) -> None:
    _, frame = bent_frame
    hsv = cv2.cvtColor(frame.image, cv2.COLOR_BGR2HSV)
    hue_at = lambda xy: int(hsv[round(xy[1]), round(xy[0]), 0])  # noqa: E731
    assert 50 <= hue_at((1800, 100)) <= 75  # a corner of the photo box: green
    for joint in frame.joints_px:
        assert hue_at(joint) >= 170 or hue_at(joint) <= 10
    for base in frame.base_markers_px:
        assert 100 <= hue_at(base) <= 125


def test_c_shape_bends_to_the_tip_angle_with_growing_curvature() -> None:
    scene = synthetic_c_shape(75.0)
    steps = np.diff(scene.centreline_mm, axis=0)
    headings = np.arctan2(steps[:, 1], steps[:, 0])
    assert math.isclose(math.degrees(headings[-1]), 75.0, abs_tol=1e-9)
    assert math.isclose(np.linalg.norm(steps, axis=1).sum(), CDM_LENGTH_MM, rel_tol=1e-12)
    notch_angles = np.diff(np.concatenate([[0.0], headings]))
    assert np.all(np.diff(notch_angles) > 0)  # non-constant curvature, tighter at the tip
    assert scene.joints_mm.shape == (5, 2)


def test_positive_tip_angle_bends_towards_plus_y_which_is_image_left(
    renderer: CameraRenderer,
) -> None:
    frame = renderer.render(synthetic_c_shape(45.0))
    assert frame.joints_px[4, 0] < frame.base_markers_px.mean(axis=0)[0] - 100
    assert frame.base_markers_px[0, 0] < frame.base_markers_px[1, 0]  # +y marker on the left


def test_rendered_marker_centroid_is_the_projected_centre_without_noise() -> None:
    quiet = RenderOptions(noise_sigma_dn=0, lighting_gradient=0, vignetting=0, flicker=0)
    look = RigAppearance()
    hidden = replace(look, marker_bgr=(0.0, 0.0, 0.0), base_marker_bgr=(0.0, 0.0, 0.0))
    scene = synthetic_c_shape(-70.0)
    frame = CameraRenderer(seed=1, options=quiet, appearance=look).render(scene)
    # The same scene with black markers: img = under * (1 - alpha) + colour * alpha, twice.
    dark = CameraRenderer(seed=1, options=quiet, appearance=hidden).render(scene)
    marker = np.array(look.marker_bgr)
    for joint_px in frame.joints_px:
        u, v = (round(c) for c in joint_px)
        window = np.s_[v - 30 : v + 31, u - 30 : u + 31]
        with_marker = frame.image[window].astype(np.float64)
        black = dark.image[window].astype(np.float64)
        # with_marker - black = alpha * marker, whatever lies under the marker.
        alpha = np.clip(((with_marker - black) @ marker) / (marker @ marker), 0, 1)
        ys, xs = np.mgrid[window]
        centroid = np.array([(alpha * xs).sum(), (alpha * ys).sum()]) / alpha.sum()
        assert np.hypot(*(centroid - joint_px)) < 0.005  # 8-bit rounding is all that is left


def test_checkerboard_corners_are_where_the_renderer_says(renderer: CameraRenderer) -> None:
    rng = np.random.default_rng(3)
    rvec, tvec = renderer.random_board_pose(rng, (9, 6), 12.0)
    board = renderer.render_checkerboard((9, 6), 12.0, rvec, tvec)
    gray = cv2.cvtColor(board.image, cv2.COLOR_BGR2GRAY)
    found, corners = cv2.findChessboardCorners(gray, (9, 6))
    assert found
    corners = cv2.cornerSubPix(
        gray,
        np.asarray(corners, np.float32).reshape(-1, 1, 2),
        (7, 7),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4),
    ).reshape(-1, 2)
    # OpenCV may start the grid at either end; compare as sets of points.
    nearest = np.min(np.linalg.norm(corners[:, None] - board.corners_px[None], axis=2), axis=1)
    assert float(nearest.max()) < 0.1
