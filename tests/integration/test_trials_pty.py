"""A trial on the twin behind a real pseudo-terminal: pull the pty mid-trial, plug it back.

The rig link reaches the twin through pyserial on a pty, as it reaches an Arduino; unplugging
closes the pty (the daemon's port hangs up) and replugging makes a new one and reboots the
firmware. The trial pauses with the reason, resumes at the step it was on, and ends with every
row exactly once.
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path

from cdmsense.clock import MonotonicClock
from cdmsense.rig.link import RigLink
from cdmsense.rig.serial_port import SerialPortOpener
from cdmsense.sim.service import build_pty_twin
from cdmsense.store import Store
from cdmsense.trials import RunnerConfig, TrialManager, TrialSpec, step_plan
from support.twin import SMALL, link_timing, twin_params

SCALE = 50.0


async def test_a_pulled_pty_mid_trial_resumes_with_no_duplicate_or_missing_row(
        tmp_path: Path) -> None:
    clock = MonotonicClock(SCALE)
    twin = build_pty_twin(tmp_path / "rig.tty", twin_params(7), clock)
    twin.open()
    twin_task = asyncio.create_task(twin.run(), name="pty-twin")
    assert twin.link is not None
    link = RigLink(SerialPortOpener(str(twin.link)), link_timing(SCALE))
    link_task = asyncio.create_task(link.run(), name="rig-link")
    store = Store.open(tmp_path)
    manager = TrialManager(store, link, clock=clock,
                           config=RunnerConfig(link_backoff_s=0.02))
    try:
        await link.wait_connected(5)
        await manager.start()
        spec = TrialSpec(section=2, **{**SMALL, "max_steps": 300})
        record = manager.submit(spec)
        async with asyncio.timeout(20):
            while store.row_count(record.id) < 12:
                await asyncio.sleep(0.005)
        twin.unplug()
        async with asyncio.timeout(10):
            while manager.trial(record.id).state != "paused":
                await asyncio.sleep(0.005)
        assert "link lost" in manager.trial(record.id).reason
        held = store.row_count(record.id)
        await asyncio.sleep(0.3)
        assert store.row_count(record.id) == held
        twin.replug("dtr")  # a board with its own supply: its counts kept
        done = await manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed", done.reason
        rows = store.rows(record.id)
        plan = step_plan(spec)
        assert [r.index for r in rows] == list(range(len(plan)))
        assert [r.commanded_steps for r in rows] == [s.target_steps for s in plan]
        assert link.counters.reconnects >= 1
    finally:
        await manager.stop()
        for task in (link_task, twin_task):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        store.close()
