"""The ``--camera`` option picks one source; code above never asks which."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cdmsense.camera.factory import source_from_option
from cdmsense.camera.folder_source import ImageFolderSource
from cdmsense.camera.opencv_source import OpenCvSource
from cdmsense.camera.twin_source import TwinCameraSource
from cdmsense.sim.camera_render import CameraScene, scene_from_shape, synthetic_c_shape


class _Shape:
    """Duck-typed like the twin's world: only the two shape methods."""

    def __init__(self) -> None:
        self._scene = synthetic_c_shape(20.0)

    def centerline_mm(self) -> np.ndarray:
        return self._scene.centreline_mm

    def joint_positions_mm(self) -> np.ndarray:
        return self._scene.joints_mm


def test_option_picks_the_source(tmp_path: Path) -> None:
    scene: CameraScene = scene_from_shape(_Shape())
    assert source_from_option("none") is None
    assert isinstance(source_from_option("sim", twin_scene=lambda: scene), TwinCameraSource)
    assert isinstance(source_from_option(str(tmp_path)), ImageFolderSource)
    device = source_from_option("0")
    assert isinstance(device, OpenCvSource) and device.description == "opencv device 0"
    stream = source_from_option("rtsp://cam.local/live")
    assert isinstance(stream, OpenCvSource) and stream.description.startswith("opencv stream")
    with pytest.raises(ValueError, match="needs the twin"):
        source_from_option("sim")


def test_scene_from_a_shape_copies_its_arrays() -> None:
    shape = _Shape()
    scene = scene_from_shape(shape)
    assert np.array_equal(scene.joints_mm, shape.joint_positions_mm())
    assert scene.centreline_mm.shape[1] == 2
