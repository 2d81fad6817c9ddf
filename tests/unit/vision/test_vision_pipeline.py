"""The whole per-frame pipeline: joints in tool-frame mm, and frames it must refuse to label."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cdmsense.sim.camera_render import (
    BasePose,
    CameraRenderer,
    CameraScene,
    RenderedFrame,
    synthetic_c_shape,
)
from cdmsense.vision.pipeline import MarkerPipeline
from cdmsense.vision.tool_frame import CameraModel

Frames = list[tuple[CameraScene, RenderedFrame]]


@pytest.fixture(scope="module")
def pipeline(camera_model: CameraModel) -> MarkerPipeline:
    return MarkerPipeline(camera_model)


def test_joint_error_p99_below_a_tenth_of_a_millimetre(
    pipeline: MarkerPipeline, bend_frames: Frames
) -> None:
    errors = []
    for scene, frame in bend_frames:
        observation = pipeline.analyze(frame.image, timestamp_s=1.0, frame_seq=7)
        assert observation.flag_reason is None
        assert observation.joints_mm is not None
        errors.extend(np.linalg.norm(observation.joints_mm - scene.joints_mm, axis=1))
    errors_mm = np.asarray(errors)
    assert len(errors_mm) == 5 * len(bend_frames)
    assert np.percentile(errors_mm, 99) <= 0.1


@pytest.mark.parametrize(
    ("origin_px", "yaw_deg", "tip_deg"),
    [((1000.0, 1005.0), 15.0, -80.0), ((930.0, 1005.0), -15.0, 85.0)],
)
def test_base_pair_sets_origin_and_orientation(
    renderer: CameraRenderer,
    pipeline: MarkerPipeline,
    origin_px: tuple[float, float],
    yaw_deg: float,
    tip_deg: float,
) -> None:
    scene = synthetic_c_shape(tip_deg, base=BasePose(origin_px, yaw_deg))
    observation = pipeline.analyze(renderer.render(scene).image, 0.0)
    assert observation.joints_mm is not None, observation.flag_reason
    assert np.linalg.norm(observation.joints_mm - scene.joints_mm, axis=1).max() < 0.1


def test_observation_keeps_pixels_in_joint_order(
    pipeline: MarkerPipeline, bent_frame: tuple[CameraScene, RenderedFrame]
) -> None:
    _, frame = bent_frame
    observation = pipeline.analyze(frame.image, 2.5, 3)
    assert (observation.timestamp_s, observation.frame_seq) == (2.5, 3)
    assert np.linalg.norm(observation.red_px - frame.joints_px, axis=1).max() < 0.1
    assert observation.red_px.shape == (5, 2) and observation.blue_px.shape == (2, 2)
    assert observation.joints_mm is not None and not observation.joints_mm.flags.writeable


def _occlude(image: np.ndarray, centre_px: np.ndarray) -> None:
    u, v = (round(c) for c in centre_px)
    cv2.circle(image, (u, v), 26, (205, 210, 212), -1)  # a finger of body-coloured tape


def _stray(image: np.ndarray, centre_px: tuple[int, int]) -> None:
    cv2.circle(image, centre_px, 16, (40, 35, 190), -1, cv2.LINE_AA)  # a red cable tie


def test_an_occluded_marker_flags_the_frame(
    pipeline: MarkerPipeline, bent_frame: tuple[CameraScene, RenderedFrame]
) -> None:
    _, frame = bent_frame
    image = frame.image.copy()
    _occlude(image, frame.joints_px[2])
    observation = pipeline.analyze(image, 0.0)
    assert observation.joints_mm is None
    assert observation.flag_reason == "found 4 red markers, expected 5"
    assert observation.red_count == 4


def test_a_stray_red_blob_flags_the_frame(
    pipeline: MarkerPipeline, bent_frame: tuple[CameraScene, RenderedFrame]
) -> None:
    _, frame = bent_frame
    image = frame.image.copy()
    _stray(image, (1600, 700))
    observation = pipeline.analyze(image, 0.0)
    assert observation.joints_mm is None
    assert observation.flag_reason == "found 6 red markers, expected 5"


def test_occlusion_plus_stray_blob_is_not_labelled_as_five_joints(
    pipeline: MarkerPipeline, bent_frame: tuple[CameraScene, RenderedFrame]
) -> None:
    _, frame = bent_frame
    image = frame.image.copy()
    _occlude(image, frame.joints_px[3])
    _stray(image, (1600, 700))
    observation = pipeline.analyze(image, 0.0)
    assert observation.joints_mm is None
    assert observation.flag_reason is not None and "outside" in observation.flag_reason


def test_a_hidden_base_marker_flags_the_frame(
    pipeline: MarkerPipeline, bent_frame: tuple[CameraScene, RenderedFrame]
) -> None:
    _, frame = bent_frame
    image = frame.image.copy()
    _occlude(image, frame.base_markers_px[0])
    observation = pipeline.analyze(image, 0.0)
    assert observation.joints_mm is None
    assert observation.flag_reason == "found 1 blue base markers, expected 2"


def test_a_marker_cut_by_the_image_edge_flags_the_frame(
    renderer: CameraRenderer, pipeline: MarkerPipeline
) -> None:
    scene = synthetic_c_shape(0.0, base=BasePose((960.0, 1020.0)))
    frame = renderer.render(scene)
    assert frame.joints_px[4, 1] < 18  # the marker reaches past the top row
    observation = pipeline.analyze(frame.image, 0.0)
    assert observation.joints_mm is None
    assert observation.flag_reason == "1 marker(s) cut by the image edge"


def test_annotation_draws_on_a_copy(
    pipeline: MarkerPipeline, bent_frame: tuple[CameraScene, RenderedFrame]
) -> None:
    _, frame = bent_frame
    before = frame.image.copy()
    observation = pipeline.analyze(frame.image, 0.0)
    annotated = pipeline.annotate(frame.image, observation)
    assert annotated.shape == frame.image.shape
    assert np.array_equal(frame.image, before)
    assert int(np.count_nonzero(np.any(annotated != frame.image, axis=2))) > 5000
