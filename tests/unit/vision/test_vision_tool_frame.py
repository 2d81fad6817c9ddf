"""Pixels to the tool frame, and which marker is which joint."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from cdmsense.sim.camera_render import synthetic_c_shape
from cdmsense.vision.labelling import assign_joints
from cdmsense.vision.tool_frame import CameraModel, ToolFrame


def test_pixels_to_plane_and_back(camera_model: CameraModel) -> None:
    grid = np.array([[5.0, 5.0], [960.0, 540.0], [1900.0, 30.0], [40.0, 1070.0]])
    plane_mm = camera_model.to_plane_mm(grid)
    assert np.allclose(camera_model.to_px(plane_mm), grid, atol=1e-4)
    # Near the optical centre one pixel is 1/px_per_mm millimetres.
    step = camera_model.to_plane_mm(np.array([[963.7, 536.2], [973.7, 536.2]]))
    assert np.isclose(np.linalg.norm(step[1] - step[0]), 10 / camera_model.px_per_mm, rtol=1e-3)


def test_tool_frame_is_right_handed_seen_from_the_camera() -> None:
    # Base pair left/right in the image, body up the image (plane frame: Y down).
    frame = ToolFrame.from_base_markers(np.array([[-13.0, 0.0], [13.0, 0.0]]), np.array([0, -50]))
    assert np.allclose(frame.x_axis, [0.0, -1.0])  # x up the image
    assert np.allclose(frame.y_axis, [-1.0, 0.0])  # y to the image's left
    assert np.allclose(frame.to_tool(np.array([[0.0, -20.0], [-5.0, 0.0]])), [[20, 0], [0, 5]])


@given(
    st.floats(-180, 180),
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=1, max_size=6),
)
def test_to_tool_and_to_plane_are_inverse(
    angle_deg: float, ox: float, oy: float, points: list[tuple[float, float]]
) -> None:
    a = np.radians(angle_deg)
    across = np.array([np.cos(a), np.sin(a)]) * 13
    centre = np.array([ox, oy])
    base = np.array([centre - across, centre + across])
    frame = ToolFrame.from_base_markers(base, np.array([ox + across[1], oy - across[0]]))
    pts = np.array(points)
    assert np.allclose(frame.to_plane(frame.to_tool(pts)), pts, atol=1e-9)


def test_joints_are_ordered_along_the_body_from_the_base() -> None:
    joints = synthetic_c_shape(-90.0).joints_mm
    shuffled = joints[[3, 0, 4, 2, 1]]
    result = assign_joints(shuffled, expected=5, min_spacing_mm=8, max_spacing_mm=32)
    assert result.flag_reason is None
    assert np.array_equal(shuffled[list(result.order)], joints)


def test_wrong_count_and_impossible_steps_are_flagged() -> None:
    joints = synthetic_c_shape(40.0).joints_mm
    assert assign_joints(joints[:4], expected=5, min_spacing_mm=8, max_spacing_mm=32).flag_reason
    moved = joints.copy()
    moved[4] += (0.0, 40.0)  # a blob far from where the next joint could be
    result = assign_joints(moved, expected=5, min_spacing_mm=8, max_spacing_mm=32)
    assert result.order == ()
    assert result.flag_reason is not None and result.flag_reason.startswith("joint 5")
