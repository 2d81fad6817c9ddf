"""Rendered frames with known truth, made once per session (rendering 1080p costs time)."""

from __future__ import annotations

import numpy as np
import pytest

from cdmsense.sim.camera_render import CameraRenderer, CameraScene, RenderedFrame, synthetic_c_shape
from cdmsense.vision.tool_frame import CameraModel

BEND_TIPS_DEG = tuple(float(t) for t in np.linspace(-90.0, 90.0, 13))


@pytest.fixture(scope="session")
def renderer() -> CameraRenderer:
    return CameraRenderer(seed=11)


@pytest.fixture(scope="session")
def camera_model(renderer: CameraRenderer) -> CameraModel:
    lens = renderer.lens
    return CameraModel(lens.camera_matrix, lens.dist_coeffs, renderer.px_per_mm)


@pytest.fixture(scope="session")
def bend_frames(renderer: CameraRenderer) -> list[tuple[CameraScene, RenderedFrame]]:
    """One frame per tip angle from -90 to +90 degrees, non-constant curvature."""
    out = []
    for tip_deg in BEND_TIPS_DEG:
        scene = synthetic_c_shape(tip_deg)
        out.append((scene, renderer.render(scene)))
    return out


@pytest.fixture(scope="session")
def bent_frame(
    bend_frames: list[tuple[CameraScene, RenderedFrame]],
) -> tuple[CameraScene, RenderedFrame]:
    """The +60 degree frame, for tests that edit one image."""
    index = BEND_TIPS_DEG.index(60.0)
    return bend_frames[index]
