"""The digital twin's camera: renders whatever scene the twin's world holds right now."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cdmsense.camera.pacing import FramePacer
from cdmsense.camera.source import FrameSourceError, Image
from cdmsense.sim.camera_render import CameraRenderer, CameraScene

FloatArray = NDArray[np.float64]
MIN_SQUARE_PX = 16  # at the CDM plane: tilted views farther away show them at half that or less


@dataclass(frozen=True, slots=True)
class NominalLens:
    """What a source knows of its own optics before any calibration (the twin: its lens)."""

    camera_matrix: FloatArray  # 3x3
    dist_coeffs: FloatArray  # OpenCV order (k1, k2, p1, p2, k3)
    image_size: tuple[int, int]  # (width, height) in px
    px_per_mm: float  # at the CDM plane
    description: str


@dataclass(frozen=True, slots=True)
class _Board:
    pattern: tuple[int, int]
    square_mm: float
    rvec: FloatArray
    tvec: FloatArray


class TwinCameraSource:
    """Each ``read`` asks ``scene()`` for the current scene and renders it, at ``fps``.

    ``scene`` is called from the capture thread: it should return a consistent snapshot (for
    example a :class:`CameraScene` the world replaces whole after each physics step), not read
    arrays the event loop is changing.

    It can also hold a checkerboard up to itself (:meth:`show_calibration_target`), which is what
    an operator does in front of a real camera while a calibration is captured: view 0 lies flat
    on the CDM plane (the view the scale in px/mm comes from), later views are tilted at seeded
    random poses. While a board is shown, frames are of the board instead of the scene.
    """

    def __init__(
        self,
        scene: Callable[[], CameraScene],
        renderer: CameraRenderer | None = None,
        *,
        fps: float | None = 15.0,
        target_seed: int = 0,
    ) -> None:
        self._scene = scene
        self.renderer = renderer if renderer is not None else CameraRenderer()
        self._pacer = FramePacer(fps)
        self._open = False
        self._target_seed = target_seed
        self._board: _Board | None = None  # replaced whole; the capture thread reads it once

    @property
    def description(self) -> str:
        return "twin camera"

    def open(self) -> None:
        self._pacer.reset()
        self._open = True

    def read(self) -> Image:
        if not self._open:
            raise FrameSourceError(f"{self.description}: not open")
        self._pacer.wait()
        board = self._board
        if board is not None:
            return self.renderer.render_checkerboard(
                board.pattern, board.square_mm, board.rvec, board.tvec
            ).image
        return self.renderer.render(self._scene()).image

    def close(self) -> None:
        self._open = False

    # ----------------------------------------------------------------- capabilities

    def nominal_lens(self) -> NominalLens:
        """The renderer's own lens: exact for the twin, so it needs no calibration."""
        lens = self.renderer.lens
        return NominalLens(
            camera_matrix=lens.camera_matrix.copy(),
            dist_coeffs=lens.dist_coeffs.copy(),
            image_size=lens.image_size,
            px_per_mm=self.renderer.px_per_mm,
            description=f"nominal lens of the {self.description}'s renderer",
        )

    def show_calibration_target(
        self, pattern: tuple[int, int], square_mm: float, view: int
    ) -> None:
        """Show view ``view`` of a ``pattern`` board (inner corners) of ``square_mm`` squares.

        Raises :class:`ValueError` when the board cannot be fully in view at that pose.
        """
        square_px = square_mm * self.renderer.px_per_mm  # at the CDM plane, the nearest view
        if square_px < MIN_SQUARE_PX:
            raise ValueError(
                f"squares of {square_mm:g} mm are {square_px:.1f} px in the {self.description}'s"
                f" view; at least {MIN_SQUARE_PX} px are needed to find the corners"
            )
        if view == 0:
            rvec, tvec = self._flat_pose(pattern, square_mm)
        else:
            rng = np.random.default_rng([self._target_seed, view])
            try:
                rvec, tvec = self.renderer.random_board_pose(rng, pattern, square_mm)
            except RuntimeError as exc:
                raise ValueError(f"{self.description}: {exc}") from None
        self._board = _Board(pattern, float(square_mm), rvec, tvec)

    def hide_calibration_target(self) -> None:
        self._board = None

    def _flat_pose(
        self, pattern: tuple[int, int], square_mm: float
    ) -> tuple[FloatArray, FloatArray]:
        """The board laid on the CDM plane, facing the camera, centred on the optical axis."""
        cols, rows = pattern
        height_mm = self.renderer.height_mm
        rvec = np.zeros(3)
        tvec = np.array([-(cols - 1) / 2 * square_mm, -(rows - 1) / 2 * square_mm, height_mm])
        # The squares themselves (one beyond the outer inner corners) must be in the frame.
        outline = np.array([[-1, -1], [cols, -1], [cols, rows], [-1, rows]], float) * square_mm
        points = np.zeros((4, 3))
        points[:, :2] = outline
        lens = self.renderer.lens
        camera = points + tvec
        u = lens.fx_px * camera[:, 0] / camera[:, 2] + lens.cx_px
        v = lens.fy_px * camera[:, 1] / camera[:, 2] + lens.cy_px
        width, height = lens.image_size
        if not (np.all((u > 0) & (u < width)) and np.all((v > 0) & (v < height))):
            span_mm = (cols + 1) * square_mm, (rows + 1) * square_mm
            view_mm = width / lens.fx_px * height_mm, height / lens.fy_px * height_mm
            raise ValueError(
                f"a {cols}x{rows} board of {square_mm:g} mm squares ({span_mm[0]:g} x"
                f" {span_mm[1]:g} mm) does not fit in the {self.description}'s view of the CDM"
                f" plane ({math.floor(view_mm[0])} x {math.floor(view_mm[1])} mm at"
                f" {height_mm:g} mm); use smaller squares or fewer corners"
            )
        return rvec, tvec
