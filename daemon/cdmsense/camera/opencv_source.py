"""OpenCV ``VideoCapture``: a device index, a stream URL or a video file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cdmsense.camera.source import EndOfStream, FrameSourceError, Image


def parse_camera_target(text: str) -> int | str:
    """``--camera 0`` is device 0; anything else (a URL, a path) is passed to OpenCV as is."""
    return int(text) if text.strip().isdigit() else text


class OpenCvSource:
    """Frames from ``cv2.VideoCapture``; a video file ends (or loops with ``loop=True``)."""

    def __init__(
        self,
        target: int | str | Path,
        *,
        width_px: int | None = 1920,
        height_px: int | None = 1080,
        fps: float | None = None,
        loop: bool = False,
        api_preference: int = cv2.CAP_ANY,
    ) -> None:
        self._target: int | str = target if isinstance(target, int) else str(target)
        self._is_file = isinstance(target, Path) or (
            isinstance(target, str) and Path(target).is_file()
        )
        self._width_px = width_px
        self._height_px = height_px
        self._fps = fps
        self._loop = loop
        self._api = api_preference
        self._capture: cv2.VideoCapture | None = None

    @property
    def description(self) -> str:
        kind = "device" if isinstance(self._target, int) else "file" if self._is_file else "stream"
        return f"opencv {kind} {self._target}"

    def open(self) -> None:
        self.close()
        capture = cv2.VideoCapture(self._target, self._api)
        if not capture.isOpened():
            capture.release()
            raise FrameSourceError(f"{self.description}: cannot open")
        if not self._is_file:
            # Only a live camera takes these; a file or stream keeps its own size and rate.
            if self._width_px is not None:
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, self._width_px)
            if self._height_px is not None:
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self._height_px)
            if self._fps is not None:
                capture.set(cv2.CAP_PROP_FPS, self._fps)
            capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not a backlog
        self._capture = capture

    def read(self) -> Image:
        capture = self._capture
        if capture is None:
            raise FrameSourceError(f"{self.description}: not open")
        ok, image = capture.read()
        if not ok and self._is_file and self._loop:
            capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, image = capture.read()
        if not ok or image is None:
            if self._is_file:
                raise EndOfStream(f"{self.description}: end of file")
            raise FrameSourceError(f"{self.description}: no frame (device lost?)")
        return np.asarray(image, dtype=np.uint8)

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None
