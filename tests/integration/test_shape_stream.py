"""``/ws/shape`` on the real daemon (subprocess, twin behind a pty), talked to like a browser."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from support.daemon import DaemonProcess, running_daemon, wait_until
from support.ws import stalled_websocket

pytestmark = pytest.mark.slow

DESIGN_KEYS = {"type", "seq", "t", "joints", "curve", "tip_deg", "truth", "latency_us"}


def ws_url(daemon: DaemonProcess, query: str = "") -> str:
    return daemon.base_url.replace("http://", "ws://") + "/ws/shape" + query


def connected(client: httpx.Client) -> bool:
    return bool(client.get("/api/status").json()["rig"]["connected"])


async def collect(url: str, seconds: float, warmup_s: float = 0.0, **kw: Any
                  ) -> list[dict[str, Any]]:
    """Frames received for ``seconds`` after ``warmup_s`` (other clients still connecting)."""
    frames: list[dict[str, Any]] = []
    async with connect(url, compression=None, **kw) as ws:
        start = time.monotonic() + warmup_s
        while time.monotonic() < start:
            await ws.recv()
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                frames.append(json.loads(await asyncio.wait_for(ws.recv(), left)))
            except TimeoutError:
                break
    return frames


@pytest.mark.serial
async def test_frames_follow_the_samples_with_the_design_schema(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon, daemon.client() as client:
        assert wait_until(lambda: connected(client), 10)
        frames = await collect(ws_url(daemon), 2.0)
        assert 30 <= len(frames) <= 50, len(frames)  # 20 Hz
        for frame in frames:
            assert frame.keys() >= DESIGN_KEYS
            assert frame["type"] == "shape"
            assert frame["curve"][0] == [0.0, 0.0]
            assert set(frame["latency_us"]) == {"infer", "total"}
        seqs = [f["seq"] for f in frames]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost at 20 Hz
        state = client.get("/api/shape").json()
        assert state["stream"]["frames"] > 0 and state["latest"]["type"] == "shape"


@pytest.mark.serial
async def test_many_clients_a_stalled_one_and_max_hz(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon, daemon.client() as client:
        assert wait_until(lambda: connected(client), 10)
        rated = client.post("/api/rig/rate", json={"hz": 200}, headers=daemon.auth)
        assert rated.status_code == 200
        stalled = stalled_websocket(daemon.port)
        try:
            await asyncio.sleep(1.0)  # let the stalled client's buffers fill
            keepers, thinned = await asyncio.gather(
                asyncio.gather(*(collect(ws_url(daemon), 3.0, 1.0) for _ in range(3))),
                collect(ws_url(daemon, "?max_hz=10"), 3.0, 1.0))
            state = client.get("/api/shape").json()
        finally:
            stalled.close()
        # The twin skips samples when the machine is too loaded to keep its schedule (as a
        # firmware that falls behind would), so a gap in seq is not by itself a lost frame. What
        # was published is what any keeper received in the window all three were listening.
        first = max(frames[0]["seq"] for frames in keepers)
        last = min(frames[-1]["seq"] for frames in keepers)
        published = sorted({f["seq"] for frames in keepers for f in frames
                            if first <= f["seq"] <= last})
        for frames in keepers:
            seqs = [f["seq"] for f in frames]
            assert len(seqs) > 400, len(seqs)  # ~200 Hz for 3 s
            assert seqs == sorted(seqs), "frames out of order"
            assert [s for s in seqs if first <= s <= last] == published, \
                "a client that keeps up lost a frame the others received"
        assert 20 <= len(thinned) <= 35, len(thinned)
        clients = state["clients"]
        assert len(clients) >= 1 and all(c["nodelay"] and c["direct"] for c in clients)
        # Only the stalled client is left; its queue never holds more than its size.
        assert all(c["pending"] <= c["queue"] for c in clients), clients


async def test_origin_is_checked(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon:
        with pytest.raises(InvalidStatus):
            await collect(ws_url(daemon), 0.5, origin="http://evil.example")  # type: ignore[arg-type]
        ok = await collect(ws_url(daemon), 1.0,
                           origin=daemon.base_url)  # type: ignore[arg-type]
        assert ok


async def test_bad_query_is_refused(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon, pytest.raises(InvalidStatus):
        await collect(ws_url(daemon, "?queue=0"), 0.5)
