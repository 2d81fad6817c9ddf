"""Attacks on the real daemon (``cdmsense serve --rig sim`` on a real socket): oversized and
wide bodies while health is probed, trickled headers and bodies (slowloris), the token in the
logs, cross-port WebSockets, the security headers on the wire, a second daemon on one data
directory.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote

import httpx
import pytest
import websockets

from support.daemon import DaemonProcess, running_daemon, start_daemon, wait_until

pytestmark = pytest.mark.slow

HEADER_TIMEOUT_S = 2.0
BODY_TIMEOUT_S = 3.0
WRONG = "wrong-token-but-long-enough-1111"


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    env = {"CDMSENSE_HEADER_TIMEOUT_S": str(HEADER_TIMEOUT_S),
           "CDMSENSE_BODY_TIMEOUT_S": str(BODY_TIMEOUT_S)}
    with running_daemon(tmp_path_factory.mktemp("attacked"), "--rig", "sim", env=env) as d:
        with d.client() as client:
            assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 20)
        yield d


# --------------------------------------------------------------------- bodies vs. the loop


class HealthProbe:
    """``GET /api/health`` every 10 ms from a thread, each answer's latency kept (s)."""

    def __init__(self, base_url: str) -> None:
        self.base_url = base_url
        self.latencies: list[tuple[float, float]] = []  # (sent at, latency)
        self.failures: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> HealthProbe:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10)

    def _run(self) -> None:
        with httpx.Client(base_url=self.base_url, timeout=30) as client:
            while not self._stop.is_set():
                sent = time.monotonic()
                try:
                    ok = client.get("/api/health").status_code == 200
                except httpx.HTTPError as exc:
                    self.failures.append(repr(exc))
                    ok = False
                if ok:
                    self.latencies.append((sent, time.monotonic() - sent))
                time.sleep(0.01)

    def during(self, start: float, end: float) -> list[float]:
        return [lat for sent, lat in self.latencies if start <= sent <= end]


def _post_raw(port: int, path: str, body: bytes, token: str, *, chunked: bool) -> bytes:
    """POST ``body`` on a raw socket, then read what comes back until the daemon closes."""
    head = (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {token}"
            "\r\nContent-Type: application/json\r\n")
    if chunked:
        head += "Transfer-Encoding: chunked\r\n\r\n"
        payload = b"".join(b"%x\r\n%s\r\n" % (len(body[i:i + 65536]), body[i:i + 65536])
                           for i in range(0, len(body), 65536)) + b"0\r\n\r\n"
    else:
        head += f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
        payload = body
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(head.encode())
        with contextlib.suppress(OSError):  # refused before all of it was sent: that is fine
            sock.sendall(payload)
        answer = b""
        with contextlib.suppress(OSError):
            while b"\r\n\r\n" not in answer or not answer.rstrip().endswith(b"}"):
                data = sock.recv(65536)
                if not data:
                    break
                answer += data
    return answer


@pytest.mark.serial
def test_health_answers_within_100_ms_while_oversized_bodies_are_refused(
        daemon: DaemonProcess) -> None:
    wide = ("{" + ",".join(f'"k{i:07d}":0' for i in range(200_000)) + "}").encode()  # 2.6 MB
    long = b"[" + b"0," * 8_000_000 + b"0]"  # 8 million elements, 16 MB
    assert 2_500_000 < len(wide) < 2_800_000
    with HealthProbe(daemon.base_url) as probe:
        time.sleep(0.5)
        start = time.monotonic()
        answers = []
        # Refused so fast that one round is over in a few probes: go on for a second at least.
        while time.monotonic() - start < 1.0 or not answers:
            for body in (wide, long):
                for chunked in (False, True):
                    for path in ("/api/trials", "/api/campaigns"):
                        sent = time.monotonic()
                        answer = _post_raw(daemon.port, path, body, daemon.token,
                                           chunked=chunked)
                        answers.append((path, chunked, time.monotonic() - sent, answer[:200]))
        end = time.monotonic()
        time.sleep(0.3)
    for path, chunked, took_s, answer in answers:
        assert answer.startswith(b"HTTP/1.1 413"), (path, chunked, answer)
        assert took_s < 2.0, (path, chunked, took_s)
    during = probe.during(start, end)
    assert not probe.failures, probe.failures[:3]
    assert len(during) >= 20, (len(during), end - start)
    assert max(during) < 0.100, sorted(during)[-5:]
    with daemon.client() as client:
        assert client.get("/api/trials").json() == []
        assert client.get("/api/campaigns").json() == []


# --------------------------------------------------------------------- slowloris


def _trickler(port: int, head: bytes) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.sendall(head)
    sock.setblocking(False)
    return sock


def _closed_by_peer(sock: socket.socket) -> bool:
    try:
        data = sock.recv(4096)
    except BlockingIOError:
        return False
    except OSError:
        return True
    return data == b""


def test_trickled_headers_and_bodies_are_closed_within_the_timeout(
        daemon: DaemonProcess) -> None:
    heads = [b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n" for _ in range(200)]
    slow_body = (b"POST /api/trials HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json"
                 b"\r\nContent-Length: 4000\r\nAuthorization: Bearer " + daemon.token.encode()
                 + b"\r\n\r\n{")
    socks = [_trickler(daemon.port, h) for h in heads]
    body_socks = [_trickler(daemon.port, slow_body) for _ in range(5)]
    # A WebSocket outlives both deadlines: they end with its handshake.
    ws_url = daemon.base_url.replace("http://", "ws://") + "/ws/events"

    async def websocket_survives(seconds: float) -> bool:
        async with websockets.connect(ws_url, open_timeout=10) as ws:
            await asyncio.sleep(seconds)
            await ws.ping()
            return True

    ws_result: list[bool] = []
    ws_thread = threading.Thread(target=lambda: ws_result.append(asyncio.run(
        websocket_survives(HEADER_TIMEOUT_S + BODY_TIMEOUT_S + 1))), daemon=True)
    ws_thread.start()
    started = time.monotonic()
    open_heads, open_bodies = set(range(len(socks))), set(range(len(body_socks)))
    closed_at: dict[str, float] = {}
    try:
        while (open_heads or open_bodies) and time.monotonic() - started < 20:
            for group, opened, name in ((socks, open_heads, "heads"),
                                        (body_socks, open_bodies, "bodies")):
                for i in list(opened):
                    if _closed_by_peer(group[i]):
                        opened.discard(i)
                        continue
                    with contextlib.suppress(OSError):  # one more byte, as slowloris does
                        group[i].send(b"X" if name == "heads" else b" ")
                if not opened and name not in closed_at:
                    closed_at[name] = time.monotonic() - started
            time.sleep(0.25)
        with httpx.Client(base_url=daemon.base_url, timeout=5) as client:
            assert client.get("/api/health").status_code == 200
    finally:
        for sock in socks + body_socks:
            sock.close()
    ws_thread.join(30)
    assert not open_heads, f"{len(open_heads)} trickling connections still open after 20 s"
    assert not open_bodies, f"{len(open_bodies)} trickled bodies still open after 20 s"
    assert closed_at["heads"] < HEADER_TIMEOUT_S + 5, closed_at
    assert closed_at["bodies"] < HEADER_TIMEOUT_S + BODY_TIMEOUT_S + 5, closed_at
    assert ws_result == [True]


# --------------------------------------------------------------------- logs, origins, headers


async def _ws_open(url: str, origin: str | None = None) -> bool:
    headers = {"Origin": origin} if origin else {}
    try:
        async with websockets.connect(url, additional_headers=headers, open_timeout=5) as ws:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ws.recv(), 0.3)
            return True
    except websockets.exceptions.ConnectionClosed as exc:
        return exc.rcvd is None or exc.rcvd.code != 1008
    except websockets.exceptions.InvalidStatus:
        return False


def test_the_token_is_in_no_log_line_not_even_uvicorns_websocket_lines(
        daemon: DaemonProcess) -> None:
    ws = daemon.base_url.replace("http://", "ws://")
    encoded = "".join(f"%{b:02X}" for b in daemon.token.encode())
    for url in (f"{ws}/ws/events?token={daemon.token}", f"{ws}/ws/shape?token={encoded}",
                f"{ws}/ws/events?token={WRONG}"):
        assert asyncio.run(_ws_open(url))
    with daemon.client() as client:
        client.get(f"/api/status?token={quote(daemon.token)}")
        client.get(f"/api/campaigns/1/archive?token={daemon.token}")
        client.post("/api/rig/zero", headers={"Authorization": f"Bearer {WRONG}"})
    assert wait_until(lambda: daemon.log_text().count('"WebSocket /ws/') >= 3, 5), (
        daemon.log_text()[-3000:])
    log = daemon.log_text()
    lines = [line for line in log.splitlines() if daemon.token in line or encoded in line]
    # Only the dashboard URL printed at start (on stdout, for the operator) carries it.
    assert len(lines) == 1 and lines[0].strip().startswith("http://127.0.0.1:"), lines
    assert WRONG not in log
    assert '"WebSocket /ws/events?token=***" [accepted]' in log


def test_a_websocket_from_another_port_of_this_host_is_refused(daemon: DaemonProcess) -> None:
    url = daemon.base_url.replace("http://", "ws://") + "/ws/events"
    assert asyncio.run(_ws_open(url, f"http://127.0.0.1:{daemon.port}"))
    assert not asyncio.run(_ws_open(url, f"http://127.0.0.1:{daemon.port + 1}"))
    assert not asyncio.run(_ws_open(url, f"http://localhost:{daemon.port}"))


def test_security_headers_on_the_wire(daemon: DaemonProcess) -> None:
    with daemon.client() as client:
        for answer in (client.get("/"), client.get("/api/health"), client.get("/static/app.js"),
                       client.get("/api/trials/77"), client.post("/api/trials", json={})):
            assert "frame-ancestors 'none'" in answer.headers["content-security-policy"]
            assert answer.headers["x-frame-options"] == "DENY"
            assert answer.headers["x-content-type-options"] == "nosniff"


# --------------------------------------------------------------------- one daemon per directory


def test_a_second_daemon_on_the_same_data_directory_is_refused(tmp_path: Path) -> None:
    data = tmp_path / "data"
    spec = {"section": 1, "direction": "positive", "max_steps": 300, "increment": 10,
            "settle_s": 0.05, "samples_per_step": 2, "frames_per_step": 0}
    with running_daemon(data, "--rig", "sim") as first, first.client() as client:
        assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 20)
        link = data / "sim-rig.tty"
        target = os.readlink(link)
        trial = client.post("/api/trials", json=spec, headers=first.auth).json()
        assert wait_until(lambda: client.get(f"/api/trials/{trial['id']}").json()["state"]
                          == "running", 20)
        with pytest.raises(RuntimeError) as refused:
            second = start_daemon(data, "--rig", "sim", startup_timeout_s=30)
            second.stop()
        message = str(refused.value)
        assert "exited with 1" in message, message
        assert f"in use by another cdmsense daemon (pid {first.proc.pid})" in message, message
        # The first daemon's twin link, trial and store are as they were.
        assert os.readlink(link) == target
        status = client.get(f"/api/trials/{trial['id']}").json()
        assert status["state"] == "running", status
        assert client.get("/api/status").json()["rig"]["connected"]
        assert wait_until(lambda: client.get(f"/api/trials/{trial['id']}").json()["state"]
                          == "completed", 90, 0.1), client.get(f"/api/trials/{trial['id']}").json()
        rows = client.get(f"/api/trials/{trial['id']}/rows").json()["rows"]
        assert [r["index"] for r in rows] == list(range(61))
    # Once the first has stopped, the directory is free again.
    with running_daemon(data, "--rig", "sim") as again, again.client() as client:
        assert client.get(f"/api/trials/{trial['id']}").json()["state"] == "completed"
