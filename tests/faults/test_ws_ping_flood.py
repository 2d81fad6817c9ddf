"""A WebSocket client that never reads but sends pings as fast as it can.

Every ping is answered with a pong of the same payload. Both WebSocket servers of the daemon
(its own for ``/ws/shape``, ``api/shape_socket.py``; uvicorn's sans-I/O one for
``/ws/events``) kept reading such a client and queueing a pong for each of its pings in
memory: 32 MB of pings grew the daemon by about as much, without bound. A client the daemon
cannot write to is no longer read either (``api/ws_protocol.py`` for uvicorn's), so its
pings wait in its own socket (TCP pushes back on the sender).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from support.daemon import connected, running_daemon, wait_until
from support.ws import stalled_websocket
from support.ws_flood import flood_pings

pytestmark = pytest.mark.slow

FLOOD_BYTES = 32 * 1024 * 1024
RSS_GROWTH_LIMIT_KB = 12 * 1024  # the kernel's socket buffers are not the daemon's RSS


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_a_client_flooding_pings_without_reading_does_not_grow_the_daemon(
        tmp_path: Path) -> None:
    with running_daemon(tmp_path / "data", "--rig", "sim") as daemon, \
            daemon.client() as client:
        assert wait_until(lambda: connected(client), 20)
        for path in ("/ws/shape", "/ws/events"):
            flooder = stalled_websocket(daemon.port, path)
            try:
                time.sleep(0.3)
                before = _rss_kb(daemon.proc.pid)
                sent = flood_pings(flooder, FLOOD_BYTES, deadline_s=8.0)
                time.sleep(0.3)  # what was sent has been read (or not)
                after = _rss_kb(daemon.proc.pid)
                assert client.get("/api/health").status_code == 200
                assert after - before < RSS_GROWTH_LIMIT_KB, (
                    f"{path}: daemon RSS {before} -> {after} kB after {sent / 2**20:.1f} MiB "
                    "of pings")
            finally:
                flooder.close()
        assert wait_until(lambda: client.get("/api/shape").json()["clients"] == [], 10)
        assert wait_until(lambda: client.get("/api/status").json()["clients"]["events"] == 0,
                          10), client.get("/api/status").json()["clients"]
