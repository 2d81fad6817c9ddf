"""Process and resource faults of the real daemon (``cdmsense serve --rig sim`` as a subprocess).

- SIGKILL in the middle of a campaign, then a restart on the same data directory;
- the disk filling up while rows are written (a tiny tmpfs when this runs as root; otherwise
  the daemon runs under RLIMIT_FSIZE, which fails its writes the same way);
- a stalled WebSocket client on /ws/shape (connects, never reads) beside clients that read;
- 200 clients connecting and leaving on /ws/shape and /ws/events.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import websockets

from support.daemon import (
    FAST_TWIN,
    SHORT_TRIAL,
    connected,
    rows_of,
    running_daemon,
    start_daemon,
    wait_until,
)
from support.disk import fill, integrity
from support.ws import stalled_websocket

pytestmark = pytest.mark.slow

DB = "cdmsense.sqlite3"
def proc_status(pid: int) -> dict[str, int]:
    out = {"fds": len(os.listdir(f"/proc/{pid}/fd"))}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("VmRSS:", "Threads:")):
            out[line.split(":")[0]] = int(line.split()[1])
    return out


# --------------------------------------------------------------------- SIGKILL mid-campaign


def test_sigkill_mid_campaign_then_restart_keeps_every_row_and_resumes(tmp_path: Path) -> None:
    data = tmp_path / "data"
    spec = {"label": "kill", "sections": [1], "repeats": 3, **SHORT_TRIAL}
    daemon = start_daemon(data, "--rig", "sim")
    try:
        with daemon.client() as client:
            assert wait_until(lambda: connected(client), 20)
            created = client.post("/api/campaigns", json=spec, headers=daemon.auth)
            assert created.status_code == 201, created.text
            campaign = created.json()
            cid = campaign["id"]
            trial_ids = [t["id"] for t in campaign["trials"]]
            assert wait_until(lambda: len(rows_of(client, trial_ids[1])) >= 6, 60, 0.02)
            seen = {tid: rows_of(client, tid) for tid in trial_ids}
            daemon.proc.send_signal(signal.SIGKILL)
            daemon.proc.wait(10)
    finally:
        daemon.stop()
    assert daemon.proc.returncode == -signal.SIGKILL
    assert len(seen[trial_ids[0]]) == 21 and len(seen[trial_ids[1]]) >= 6

    # The restarted daemon's twin runs 10x fast (FAST_TWIN): what follows checks rows and states,
    # not timing, and the resumed campaign's 36 rows were most of this test's time.
    with running_daemon(data, "--rig", "sim", env=FAST_TWIN) as again, again.client() as client:
        assert "now interrupted" in again.log_text() or wait_until(
            lambda: "now interrupted" in again.log_text(), 5)
        assert integrity(data / DB) == "ok"
        status = client.get(f"/api/campaigns/{cid}").json()
        assert status["state"] == "interrupted" and status["reason"]
        states = [t["state"] for t in status["trials"]]
        assert states[0] == "completed" and states[1] == "interrupted", states
        assert states[2] == "interrupted"  # it was still queued
        for tid in trial_ids:
            after = rows_of(client, tid)
            assert [r["index"] for r in after] == list(range(len(after)))  # once each, no gap
            assert after[:len(seen[tid])] == seen[tid]  # every committed row, unchanged
        assert wait_until(lambda: connected(client), 20)
        resumed = client.post(f"/api/campaigns/{cid}/resume", headers=again.auth)
        assert resumed.status_code == 200, resumed.text
        assert wait_until(lambda: client.get(f"/api/campaigns/{cid}").json()["state"]
                          not in ("queued", "running"), 90, 0.1)
        final = client.get(f"/api/campaigns/{cid}").json()
        assert final["state"] == "completed", final
        for tid in trial_ids:
            after = rows_of(client, tid)
            assert [r["index"] for r in after] == list(range(21))
            assert after[:len(seen[tid])] == seen[tid]
    assert integrity(data / DB) == "ok"


# --------------------------------------------------------------------- disk full


@contextlib.contextmanager
def small_disk(path: Path, size: str) -> Iterator[bool]:
    """A tmpfs of ``size`` at ``path`` when we may mount one; ``False`` when we may not."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        yield False
        return
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, check=False)
    if done.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def test_a_full_disk_fails_the_trial_cleanly_and_the_daemon_keeps_serving(
        tmp_path: Path) -> None:
    mount = tmp_path / "disk"
    with small_disk(mount, "24m") as mounted:
        if not mounted:
            pytest.skip("no tmpfs can be mounted here (needs root)")
        data = mount / "data"
        spec = {"section": 1, **SHORT_TRIAL, "max_steps": 1440, "direction": "both"}
        with running_daemon(data, "--rig", "sim") as daemon, daemon.client() as client:
            assert wait_until(lambda: connected(client), 20)
            created = client.post("/api/trials", json=spec, headers=daemon.auth).json()
            tid = created["id"]
            assert wait_until(lambda: len(rows_of(client, tid)) >= 5, 60, 0.02)
            filler = fill(mount)
            kept = rows_of(client, tid)
            ended = wait_until(lambda: client.get(f"/api/trials/{tid}").json()["state"]
                               not in ("queued", "running", "paused"), 30, 0.05)
            trial = client.get(f"/api/trials/{tid}").json()
            if not ended:
                print(daemon.log_text()[-6000:])
            assert ended, trial
            assert trial["state"] == "failed", trial
            assert "disk" in trial["reason"], trial["reason"]
            assert client.get("/api/health").json()["status"] == "ok"
            rows = rows_of(client, tid)
            assert rows[:len(kept)] == kept
            assert [r["index"] for r in rows] == list(range(len(rows)))
            assert trial["progress"]["done"] == len(rows) < 578
            # Room again: the daemon goes on working without a restart.
            filler.unlink()
            again = client.post("/api/trials", json={"section": 1, **SHORT_TRIAL},
                                headers=daemon.auth).json()
            assert wait_until(lambda: client.get(f"/api/trials/{again['id']}").json()["state"]
                              == "completed", 60, 0.05)
            assert integrity(data / DB) == "ok"
        assert integrity(data / DB) == "ok"


# --------------------------------------------------------------------- a stalled client


async def count_frames(url: str, seconds: float) -> list[int]:
    async with websockets.connect(url, open_timeout=10) as ws:
        seqs = []
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            with contextlib.suppress(TimeoutError):
                seqs.append(json.loads(await asyncio.wait_for(ws.recv(), left))["seq"])
        return seqs


@pytest.mark.serial
def test_a_stalled_shape_client_never_slows_the_others_or_grows_the_daemon(
        tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim", "--sample-rate", "200") as daemon, \
            daemon.client() as client:
        assert wait_until(lambda: connected(client), 20)
        client.post("/api/rig/rate", json={"hz": 200}, headers=daemon.auth).raise_for_status()
        url = daemon.base_url.replace("http://", "ws://") + "/ws/shape"
        alone = asyncio.run(count_frames(url, 2.0))
        stalled = stalled_websocket(daemon.port)
        try:
            # ~350 B frames at 200 Hz: the kernel's socket buffers (up to 4 MB here) take the
            # first minute of them; the daemon's own share must stay bounded all along.
            time.sleep(2.0)
            before = proc_status(daemon.proc.pid)

            async def readers() -> list[list[int]]:
                return list(await asyncio.gather(*(count_frames(url, 4.0) for _ in range(3))))

            beside = asyncio.run(readers())
            time.sleep(2.0)
            after = proc_status(daemon.proc.pid)
            held = client.get("/api/shape").json()["clients"]
        finally:
            stalled.close()
        assert len(held) == 1 and held[0]["pending"] <= held[0]["queue"], held
        rate_alone = len(alone) / 2.0
        assert rate_alone > 150  # 200 Hz of frames, less what a loaded machine costs
        for seqs in beside:
            assert len(seqs) / 4.0 > 0.8 * rate_alone, (len(seqs), rate_alone)
            assert seqs == sorted(seqs)
        assert after["VmRSS"] - before["VmRSS"] < 8 * 1024, (before, after)  # kB
        assert after["fds"] <= before["fds"] + 4  # the three readers' sockets, at most


# --------------------------------------------------------------------- 200 clients


async def churn(base: str, n: int) -> int:
    """``n`` clients, a few at a time, each connecting, reading a message or not, leaving."""
    ok = 0
    sem = asyncio.Semaphore(20)

    async def one(i: int) -> None:
        nonlocal ok
        path = "/ws/shape" if i % 2 == 0 else "/ws/events"
        async with sem:
            async with websockets.connect(base + path, open_timeout=15) as ws:
                if i % 3 == 0:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(ws.recv(), 1.0)
                ok += 1
            if i % 5 == 0:  # and some leave without a closing handshake
                pass

    await asyncio.gather(*(one(i) for i in range(n)))
    # a few that drop the TCP connection without any WebSocket close
    for _ in range(10):
        sock = await asyncio.to_thread(stalled_websocket, int(base.rsplit(":", 1)[1]))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        sock.close()  # RST
    return ok


def test_200_clients_coming_and_going_leak_nothing(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon, daemon.client() as client:
        assert wait_until(lambda: connected(client), 20)
        base = daemon.base_url.replace("http://", "ws://")
        asyncio.run(churn(base, 20))  # warm-up: first-use allocations and imports
        assert wait_until(lambda: client.get("/api/status").json()["clients"]
                          == {"events": 0, "shape": 0}, 10)
        before = proc_status(daemon.proc.pid)
        started = time.monotonic()
        assert asyncio.run(churn(base, 200)) == 200
        assert time.monotonic() - started < 60
        assert wait_until(lambda: client.get("/api/status").json()["clients"]
                          == {"events": 0, "shape": 0}, 10)
        assert client.get("/api/shape").json()["clients"] == []
        assert wait_until(lambda: proc_status(daemon.proc.pid)["fds"] <= before["fds"], 10), (
            before, proc_status(daemon.proc.pid))
        after = proc_status(daemon.proc.pid)
        # asyncio's default executor starts a worker when a call finds none idle and keeps it
        # (at most cpu_count + 4): one or two more under contention is that pool, not a leak;
        # a thread per client would be hundreds here.
        assert after["Threads"] <= before["Threads"] + 2, (before, after)
        assert after["VmRSS"] - before["VmRSS"] < 10 * 1024, (before, after)
        assert client.get("/api/health").json()["status"] == "ok"
        assert connected(client)
