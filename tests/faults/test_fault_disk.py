"""Two full disks in one run of the real daemon: both trials end ``failed`` with the cause.

The disk is a 24 MB tmpfs that only the daemon sees: it runs in its own mount namespace
(``unshare --user --map-root-user --mount``, which needs no root where unprivileged user
namespaces are allowed), and the test reaches that tmpfs through ``/proc/PID/root``. The
disk is filled by a file written there, as any other program on the machine would.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import SHORT_TRIAL, connected, rows_of, running_daemon, wait_until
from support.disk import fill, integrity
from support.private_disk import private_disk_or_skip, seen_by

pytestmark = pytest.mark.slow

def trial_state(client: httpx.Client, trial_id: int) -> dict[str, Any]:
    body: dict[str, Any] = client.get(f"/api/trials/{trial_id}").json()
    return body


def fail_on_a_full_disk(client: httpx.Client, auth: dict[str, str], disk: Path) -> int:
    spec = {"section": 1, **SHORT_TRIAL, "max_steps": 1440, "direction": "both"}  # 578 rows
    created = client.post("/api/trials", json=spec, headers=auth)
    assert created.status_code == 201, created.text
    tid = int(created.json()["id"])
    assert wait_until(lambda: len(rows_of(client, tid)) >= 5, 60, 0.02)
    filler = fill(disk)
    try:
        assert wait_until(lambda: trial_state(client, tid)["state"]
                          not in ("queued", "running", "paused"), 30, 0.05), trial_state(
            client, tid)
    finally:
        filler.unlink()  # room again, for the next trial
    return tid


def test_two_full_disks_in_one_run_both_fail_their_trial_with_the_cause(
        tmp_path: Path) -> None:
    mount, wrapper = private_disk_or_skip(tmp_path)
    with running_daemon(mount / "data", "--rig", "sim", wrapper=wrapper) as daemon, \
            daemon.client() as client:
        disk = seen_by(daemon.proc.pid, mount)
        assert (disk / "data" / "cdmsense.sqlite3").exists()
        assert not (mount / "data").exists()  # the tmpfs is the daemon's alone
        assert wait_until(lambda: connected(client), 20)
        ended = [fail_on_a_full_disk(client, daemon.auth, disk) for _ in range(2)]
        for tid in ended:
            trial = trial_state(client, tid)
            assert trial["state"] == "failed", trial
            assert "disk is full" in trial["reason"], trial["reason"]
            assert "not stored yet" not in trial["reason"], trial["reason"]
            rows = rows_of(client, tid)
            assert [r["index"] for r in rows] == list(range(len(rows)))
            assert trial["progress"]["done"] == len(rows) < 578
        assert client.get("/api/health").json()["status"] == "ok"
        again = client.post("/api/trials", json={"section": 1, **SHORT_TRIAL},
                            headers=daemon.auth).json()
        assert wait_until(lambda: trial_state(client, again["id"])["state"] == "completed",
                          60, 0.05), trial_state(client, again["id"])
        # SQLite resolves /proc/PID/root to the test's own root: check a copy (the daemon is
        # idle now, and the WAL comes along).
        copy = tmp_path / "copy"
        copy.mkdir()
        for name in ("cdmsense.sqlite3", "cdmsense.sqlite3-wal"):
            if (disk / "data" / name).exists():
                shutil.copyfile(disk / "data" / name, copy / name)
        assert integrity(copy / "cdmsense.sqlite3") == "ok"
