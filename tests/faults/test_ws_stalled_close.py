"""A ``/ws/shape`` client that reads nothing is closed at its keepalive timeout, for real.

The daemon's own server (``api/shape_socket.py``) closes a client that answers no ping. It
closed the transport, which waits for what is buffered to be sent first: to a client that
reads nothing, never (seen: still connected a minute on, past its 40 s keepalive). Here the
keepalive is 0.3 s and the client fills its buffers with pings, whose pongs it never reads.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from cdmsense.api import shape_socket
from cdmsense.api.http_protocol import server_protocol
from cdmsense.api.shape_socket import ShapeSocketServer
from cdmsense.config import Settings
from cdmsense.shape import ShapeStream
from support.server import serving
from support.shape_doubles import MM_PER_COUNT, FakeRig
from support.ws import stalled_websocket
from support.ws_flood import flood_pings


async def nothing_else(scope: object, receive: object, send: object) -> None:
    raise AssertionError("uvicorn got a request the shape server should have had")


@pytest.fixture
async def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                 ) -> AsyncIterator[tuple[int, ShapeSocketServer]]:
    monkeypatch.setattr(shape_socket, "PING_INTERVAL_S", 0.3)
    monkeypatch.setattr(shape_socket, "CLOSE_GRACE_S", 0.2)
    stream = ShapeStream(FakeRig(), mm_per_count=MM_PER_COUNT,
                         section_depths_mm=Settings().section_depths_mm)
    sockets = ShapeSocketServer(Settings(data_dir=tmp_path), "shape-token-0123456789",
                                stream.add_sink, max_clients=3)
    sockets.start()
    try:
        async with serving(nothing_else, server_protocol(10, 60, sockets.claim)) as port:
            yield port, sockets
    finally:
        sockets.stop()


async def test_a_client_that_reads_nothing_is_closed_at_its_keepalive_timeout(
        served: tuple[int, ShapeSocketServer]) -> None:
    port, sockets = served
    stalled = await asyncio.to_thread(stalled_websocket, port)
    try:
        async with asyncio.timeout(5):
            while not sockets.clients:
                await asyncio.sleep(0.01)
        # Its pongs fill every buffer between us and it (it reads nothing).
        sent = await asyncio.to_thread(flood_pings, stalled, 8 * 2**20, 2.0)
        assert sent > 0
        async with asyncio.timeout(5):  # two keepalives and the grace: ~0.8 s
            while sockets.clients:
                await asyncio.sleep(0.05)
    finally:
        stalled.close()
