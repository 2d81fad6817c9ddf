"""Reading the live shape as a client does: frames off ``/ws/shape`` that pass a test's filter."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from typing import Any

from websockets.asyncio.client import connect

Frame = dict[str, Any]


async def shape_frames(base_url: str, want: int, accept: Callable[[Frame], bool],
                       timeout_s: float = 20.0) -> list[Frame]:
    """Up to ``want`` frames for which ``accept`` holds, within ``timeout_s`` (fewer if the
    stream does not give them in time: the caller's assertion says what was missing)."""
    url = base_url.replace("http://", "ws://") + "/ws/shape"
    got: list[Frame] = []
    deadline = time.monotonic() + timeout_s
    async with connect(url, compression=None) as ws:
        while len(got) < want and (left := deadline - time.monotonic()) > 0:
            try:
                frame: Frame = json.loads(await asyncio.wait_for(ws.recv(), left))
            except TimeoutError:
                break
            if accept(frame):
                got.append(frame)
    return got
