"""A ``/ws/events`` client that reads nothing is closed at its keepalive timeout, for real.

uvicorn closes a client that answers no keepalive ping with ``transport.close()``, which waits
for what is buffered to be sent: to a client that reads nothing, never. The daemon's protocol
(``api/ws_protocol.py``) aborts it after a grace. Here uvicorn runs in the test's loop with
that protocol and a 0.3 s keepalive; the client fills its buffers with pings it never reads
the pongs of.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator

import pytest
import uvicorn
from starlette.applications import Starlette
from starlette.routing import WebSocketRoute
from starlette.websockets import WebSocket

from cdmsense.api import ws_protocol
from cdmsense.api.ws_protocol import FlowControlledWebSocketProtocol
from support.ws import stalled_websocket
from support.ws_flood import flood_pings

open_sockets: set[WebSocket] = set()


async def events(websocket: WebSocket) -> None:
    await websocket.accept()
    open_sockets.add(websocket)
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
    finally:
        open_sockets.discard(websocket)


@pytest.fixture
async def port(monkeypatch: pytest.MonkeyPatch) -> AsyncIterator[int]:
    monkeypatch.setattr(ws_protocol, "CLOSE_GRACE_S", 0.2)
    app = Starlette(routes=[WebSocketRoute("/ws/events", events)])
    config = uvicorn.Config(app, ws=FlowControlledWebSocketProtocol, lifespan="off",
                            log_config=None, access_log=False, ws_ping_interval=0.3,
                            ws_ping_timeout=0.3)
    server = uvicorn.Server(config)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    task = asyncio.create_task(server.serve(sockets=[sock]))
    try:
        async with asyncio.timeout(10):
            while not server.started:
                await asyncio.sleep(0.01)
        yield int(sock.getsockname()[1])
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 10)


async def test_a_client_that_reads_nothing_is_closed_at_its_keepalive_timeout(
        port: int) -> None:
    stalled = await asyncio.to_thread(stalled_websocket, port, "/ws/events")
    try:
        async with asyncio.timeout(5):
            while not open_sockets:
                await asyncio.sleep(0.01)
        assert await asyncio.to_thread(flood_pings, stalled, 8 * 2**20, 2.0) > 0
        async with asyncio.timeout(5):  # a keepalive, its timeout and the grace: ~0.8 s
            while open_sockets:
                await asyncio.sleep(0.05)
    finally:
        stalled.close()
