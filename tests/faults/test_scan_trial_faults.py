"""A scan trial (the bend held, both racks sweeping the depth) under a pulled cable and under
``kill -9``: it resumes on the step it was on, every row once, and every row measured with
the racks at that row's planned depth (the racks are the scan's: a resumed step that assumed
them where they were would record the wrong depth).

The cable is pulled twice, once while the racks slide and once while the row is sampled
(in-process twin, sped up); the daemon is killed mid-trial for real (``cdmsense serve`` on the
pty twin, restarted on the same data directory; its twin restarts with the racks at 0).
"""

from __future__ import annotations

import asyncio
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from cdmsense.trials import TrialSpec, step_plan
from support.daemon import FAST_TWIN, connected, rows_of, running_daemon, start_daemon, wait_until
from support.twin import Bench, assert_contiguous, bench, wait_rows, wait_state

SCAN: dict[str, Any] = {"depth_mm": 2.0, "direction": "positive", "pattern": "scan",
                        "max_steps": 20, "increment": 10, "scan_levels": 2, "scan_depths": 3,
                        "scan_min_mm": 2.0, "scan_max_mm": 8.0, "settle_s": 0.05,
                        "samples_per_step": 2, "frames_per_step": 0}
ROWS = 11  # 2 levels x (3 depths down, 2 back up) + the return to 0
DEPTH_TOLERANCE_MM = 1.0  # SLIDE is closed-loop on the encoders (about 0.1 mm here)


def _depth_errors(rows: list[tuple[int, float, float]], spec: TrialSpec) -> list[Any]:
    """Rows whose encoders are off the planned depth of their step."""
    plan = step_plan(spec)
    return [(index, plan[index].scan_depth_mm, e_l, e_r) for index, e_l, e_r in rows
            if plan[index].scan_depth_mm is not None and (
                abs(e_l - plan[index].scan_depth_mm) > DEPTH_TOLERANCE_MM
                or abs(e_r - plan[index].scan_depth_mm) > DEPTH_TOLERANCE_MM)]


async def _pull_while(b: Bench, trial_id: int, activity: str) -> None:
    async with asyncio.timeout(20):
        while activity not in (b.manager.trial_status(trial_id).activity or ""):
            await asyncio.sleep(0.0005)
    b.twin.opener.unplug()
    await wait_state(b, trial_id, "paused")
    assert "link lost" in b.manager.trial(trial_id).reason
    await asyncio.sleep(0.2)
    b.twin.opener.replug("dtr")  # a board with its own supply: its counts kept


async def test_a_cable_pulled_mid_scan_resumes_on_the_same_step_at_its_depth(
        tmp_path: Path) -> None:
    spec = TrialSpec(**SCAN)
    assert len(step_plan(spec)) == ROWS
    async with bench(tmp_path) as b:
        record = b.manager.submit(spec)
        await wait_rows(b, record.id, 2)
        await _pull_while(b, record.id, "step")  # sliding or sampling, whichever comes
        await wait_rows(b, record.id, 5)
        await _pull_while(b, record.id, "step")
        done = await b.manager.wait_trial(record.id, timeout_s=60)
        assert done.state == "completed", done.reason
        assert_contiguous(b, record.id, spec)
        rows = [(r.index, r.e_l_mm, r.e_r_mm) for r in b.store.rows(record.id)]
        assert not _depth_errors(rows, spec), _depth_errors(rows, spec)


@pytest.mark.slow
def test_kill_9_mid_scan_trial_then_resume_keeps_every_row_once_at_its_depth(
        tmp_path: Path) -> None:
    data = tmp_path / "data"
    spec = TrialSpec(**SCAN)
    daemon = start_daemon(data, "--rig", "sim")
    try:
        with daemon.client() as client:
            assert wait_until(lambda: connected(client), 20)
            created = client.post("/api/trials", json=SCAN, headers=daemon.auth)
            assert created.status_code == 201, created.text
            trial_id = created.json()["id"]
            assert wait_until(lambda: len(rows_of(client, trial_id)) >= 5, 60, 0.01)
            seen = rows_of(client, trial_id)
            daemon.proc.send_signal(signal.SIGKILL)
            daemon.proc.wait(10)
    finally:
        daemon.stop()
    # The restarted daemon's twin runs 10x fast (FAST_TWIN): its checks are rows and depths.
    with running_daemon(data, "--rig", "sim", env=FAST_TWIN) as again, again.client() as client:
        assert wait_until(lambda: connected(client), 20)
        before = rows_of(client, trial_id)
        assert before[:len(seen)] == seen and len(before) < ROWS
        resumed = client.post(f"/api/trials/{trial_id}/resume", headers=again.auth)
        assert resumed.status_code == 200, resumed.text
        deadline = time.monotonic() + 60
        while client.get(f"/api/trials/{trial_id}").json()["state"] != "completed":
            assert time.monotonic() < deadline, client.get(f"/api/trials/{trial_id}").json()
            time.sleep(0.05)
        rows = rows_of(client, trial_id)
        assert [r["index"] for r in rows] == list(range(ROWS))
        assert rows[:len(before)] == before
        got = [(r["index"], r["E_L"], r["E_R"]) for r in rows]
        assert not _depth_errors(got, spec), _depth_errors(got, spec)
