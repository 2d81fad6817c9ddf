"""The digital twin's camera: renders whatever scene the twin's world holds right now."""

from __future__ import annotations

from collections.abc import Callable

from cdmsense.camera.pacing import FramePacer
from cdmsense.camera.source import FrameSourceError, Image
from cdmsense.sim.camera_render import CameraRenderer, CameraScene


class TwinCameraSource:
    """Each ``read`` asks ``scene()`` for the current scene and renders it, at ``fps``.

    ``scene`` is called from the capture thread: it should return a consistent snapshot (for
    example a :class:`CameraScene` the world replaces whole after each physics step), not read
    arrays the event loop is changing.
    """

    def __init__(
        self,
        scene: Callable[[], CameraScene],
        renderer: CameraRenderer | None = None,
        *,
        fps: float | None = 15.0,
    ) -> None:
        self._scene = scene
        self.renderer = renderer if renderer is not None else CameraRenderer()
        self._pacer = FramePacer(fps)
        self._open = False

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
        return self.renderer.render(self._scene()).image

    def close(self) -> None:
        self._open = False
