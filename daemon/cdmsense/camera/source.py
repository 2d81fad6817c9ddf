"""The one interface every frame source implements, and what it hands out."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]


class FrameSourceError(OSError):
    """The source cannot give a frame now (device gone, stream dropped, unreadable file)."""


class EndOfStream(Exception):
    """A finite source (a video file, a replay without looping) has no more frames."""


class FrameSource(Protocol):
    """A camera, real or simulated. Blocking calls: the camera task runs them in its thread.

    ``open`` may be called again after a failure (the task reconnects with back-off); ``read``
    blocks until the next frame, raises :class:`FrameSourceError` when the source is lost and
    :class:`EndOfStream` when a finite source is done; ``close`` is safe to call twice.
    """

    @property
    def description(self) -> str: ...

    def open(self) -> None: ...

    def read(self) -> Image: ...

    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class Frame:
    """One captured image: BGR, with the capture's sequence number and clock time."""

    image: Image
    seq: int
    timestamp_s: float
