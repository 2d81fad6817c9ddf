"""The e-stop is accepted even when the daemon has as many connections as it allows.

uvicorn's connection limit answered 503 to every request beyond it, the e-stop's too, and let
WebSocket upgrades past it: idle ``/ws/events`` sockets, which need no token on loopback, made
``POST /api/rig/stop`` fail with 503 while README says the e-stop is always accepted (issue 11,
item 2). Now the cap (``CDMSENSE_MAX_CONNECTIONS``) holds for WebSockets too, and the e-stop has
connections of its own beyond it. The real daemon, its cap set to 8.

Also: the answers the connection guard writes itself (over the cap, a malformed first request,
which uvicorn used to answer with a bare 400) carry the security headers like every other.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import Iterator

import httpx
import pytest
import websockets

from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = pytest.mark.slow

CAP = 8


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with running_daemon(tmp_path_factory.mktemp("cap"), "--rig", "sim", "--camera", "none",
                        env={"CDMSENSE_MAX_CONNECTIONS": str(CAP)}) as daemon:
        with daemon.client() as client:
            assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 20)
        yield daemon


async def _fill_and_stop(daemon: DaemonProcess) -> None:
    url = daemon.base_url.replace("http://", "ws://") + "/ws/events"
    async with contextlib.AsyncExitStack() as held:
        for _ in range(CAP):
            await held.enter_async_context(websockets.connect(url, open_timeout=10))
        async with httpx.AsyncClient(base_url=daemon.base_url, timeout=10) as client:
            stopped = await client.post("/api/rig/stop")  # no token, every slot taken
            assert stopped.status_code == 200, stopped.text
            assert stopped.json()["estop"]["state"] == "estopped"
        # The cap holds for WebSockets too: one more is refused.
        with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
            async with websockets.connect(url, open_timeout=10):
                pass
        assert refused.value.response.status_code == 503
        async with httpx.AsyncClient(base_url=daemon.base_url, timeout=10) as client:
            busy = await client.get("/api/status")
            assert busy.status_code == 503, busy.text
            assert "e-stop is still accepted" in busy.json()["detail"]
            assert busy.headers["x-content-type-options"] == "nosniff"
            assert "frame-ancestors 'none'" in busy.headers["content-security-policy"]


def test_the_estop_gets_through_when_every_connection_is_taken(daemon: DaemonProcess) -> None:
    asyncio.run(_fill_and_stop(daemon))
    with daemon.client() as client:  # the sockets are gone: the daemon answers everyone again
        assert wait_until(lambda: client.get("/api/health").status_code == 200, 10)
        assert client.get("/api/status").json()["estop"]["state"] == "estopped"
        assert client.post("/api/rig/reset", headers=daemon.auth).status_code == 200


def test_a_malformed_request_is_answered_with_the_security_headers(
        daemon: DaemonProcess) -> None:
    for raw in (b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nno colon here\r\n\r\n",
                b"GARBAGE\r\n\r\n"):
        with socket.create_connection(("127.0.0.1", daemon.port), timeout=10) as conn:
            conn.sendall(raw)
            answer = b""
            while chunk := conn.recv(65536):
                answer += chunk
        head = answer.split(b"\r\n\r\n", 1)[0].decode().lower()
        assert head.startswith("http/1.1 400"), head
        assert "x-content-type-options: nosniff" in head and "x-frame-options: deny" in head
        assert "frame-ancestors 'none'" in head
    with daemon.client() as client:
        assert client.get("/api/health").status_code == 200


def _answers(port: int, *parts: bytes) -> list[bytes]:
    """Send ``parts`` one by one (a pause between, so each is its own packet) and return the
    heads of every answer the daemon wrote before it closed."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as conn:
        for part in parts:
            conn.sendall(part)
            time.sleep(0.2)
        answer = b""
        while chunk := conn.recv(65536):
            answer += chunk
    return [b"HTTP/1.1 " + block.split(b"\r\n\r\n", 1)[0]
            for block in answer.split(b"HTTP/1.1 ")[1:]]


def test_a_body_or_a_later_request_http_cannot_read_is_answered_with_the_headers_too(
        daemon: DaemonProcess) -> None:
    """README "every response carries a Content-Security-Policy ...": on 732e151 a malformed
    chunk after a good head, or a malformed second request on a kept-alive connection, was
    uvicorn's own 400, without them."""
    head = (b"POST /api/trials HTTP/1.1\r\nHost: 127.0.0.1\r\ncontent-type: application/json"
            b"\r\ntransfer-encoding: chunked\r\nauthorization: Bearer " + daemon.token.encode()
            + b"\r\n\r\n")
    good = b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
    for parts in ((head + b"zz\r\n",),  # one packet
                  (head, b"zz\r\n"),  # the body after the head was given to uvicorn
                  (good, b"GET /api/health HTTP/1.1\r\nno colon here\r\n\r\n")):
        heads = _answers(daemon.port, *parts)
        last = heads[-1].decode().lower()
        assert last.startswith("http/1.1 400"), (parts, heads)
        assert "x-content-type-options: nosniff" in last and "x-frame-options: deny" in last
        assert "frame-ancestors 'none'" in last, (parts, last)
    with daemon.client() as client:
        assert client.get("/api/health").status_code == 200
        assert client.get("/api/trials").json() == []
