"""Keeping a simulated or replayed source at a camera's frame rate."""

from __future__ import annotations

import time


class FramePacer:
    """Sleeps so that successive frames are at least ``1 / fps`` apart (no catching up)."""

    def __init__(self, fps: float | None) -> None:
        if fps is not None and fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self._period_s = 0.0 if fps is None else 1.0 / fps
        self._next_s: float | None = None

    def wait(self) -> None:
        if self._period_s == 0.0:
            return
        now = time.monotonic()
        if self._next_s is not None and self._next_s > now:
            time.sleep(self._next_s - now)
            now = self._next_s
        self._next_s = now + self._period_s

    def reset(self) -> None:
        self._next_s = None
