"""Intel RealSense colour stream (the paper's D435), when ``pyrealsense2`` is installed.

The package is optional (``pip install 'cdmsense[realsense]'``); it is imported only when a
source is opened, and asking for a RealSense without it is a clear error at construction.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
from typing import Any

import numpy as np

from cdmsense.camera.source import FrameSourceError, Image

INSTALL_HINT = "pyrealsense2 is not installed; install it with: pip install 'cdmsense[realsense]'"


class RealSenseUnavailable(RuntimeError):
    """The RealSense SDK's Python package is not importable here."""


def realsense_available() -> bool:
    return importlib.util.find_spec("pyrealsense2") is not None


class RealSenseSource:
    """BGR colour frames from a RealSense camera (the first one, or the one with ``serial``)."""

    def __init__(
        self,
        *,
        width_px: int = 1920,
        height_px: int = 1080,
        fps: int = 30,
        serial: str | None = None,
        timeout_ms: int = 2000,
    ) -> None:
        if not realsense_available():
            raise RealSenseUnavailable(INSTALL_HINT)
        self._width_px = width_px
        self._height_px = height_px
        self._fps = fps
        self._serial = serial
        self._timeout_ms = timeout_ms
        self._pipeline: Any = None

    @property
    def description(self) -> str:
        return f"realsense {self._serial or 'first device'}"

    def open(self) -> None:
        self.close()
        rs: Any = importlib.import_module("pyrealsense2")
        pipeline = rs.pipeline()
        config = rs.config()
        if self._serial is not None:
            config.enable_device(self._serial)
        config.enable_stream(
            rs.stream.color, self._width_px, self._height_px, rs.format.bgr8, self._fps
        )
        try:
            pipeline.start(config)
        except RuntimeError as exc:
            raise FrameSourceError(f"{self.description}: {exc}") from exc
        self._pipeline = pipeline

    def read(self) -> Image:
        if self._pipeline is None:
            raise FrameSourceError(f"{self.description}: not open")
        try:
            frames = self._pipeline.wait_for_frames(self._timeout_ms)
        except RuntimeError as exc:
            raise FrameSourceError(f"{self.description}: {exc}") from exc
        colour = frames.get_color_frame()
        if not colour:
            raise FrameSourceError(f"{self.description}: frame set without colour")
        return np.array(np.asanyarray(colour.get_data()), dtype=np.uint8)

    def close(self) -> None:
        if self._pipeline is not None:
            pipeline, self._pipeline = self._pipeline, None
            with contextlib.suppress(RuntimeError):  # already stopped by the device going away
                pipeline.stop()
