"""A rig that restarts without its actuator counts, on the in-process twin (sped up) through the
real link, runner, store and the daemon's latch: each way the daemon can learn of it.

- a brown-out while the port stays open: HELLO, then ``EVT RESET,BOR`` (the detail says it);
- a USB-powered board replugged: its power-on banner is lost, the host's open resets it again and
  it says ``EVT RESET,EXT_KEPT`` with the zeros (the first sample's counts say it);
- the same with ``auto_resume`` off, and with a queued trial behind: nothing starts;
- the racks in with the tendons slack: a replug that kept the encoders latches nothing, one that
  started them at 0 latches (the rack encoder rule).
"""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

from cdmsense import protocol as p
from cdmsense.sim.inprocess import InProcessTwin
from cdmsense.trials import RunnerConfig, TrialSpec
from support.twin import SMALL, Bench, bench, wait_rows, wait_state

SPEC = TrialSpec(section=2, **{**SMALL, "max_steps": 300})  # 61 rows


def spy_on_motion(twin: InProcessTwin) -> list[p.HostMessage]:
    """Record every MOVE, SLIDE and HOME the firmware is fed from now on (the refused ones
    too: :func:`assert_latched_and_held` checks that each was)."""
    seen: list[p.HostMessage] = []
    decoder = p.LineDecoder(direction="host")
    feed = twin.driver.feed

    def spy(data: bytes) -> None:
        for item in decoder.feed(data):
            if isinstance(item, p.Move | p.Slide | p.Home):
                seen.append(item)
        feed(data)

    twin.driver.feed = spy  # type: ignore[method-assign]
    return seen


async def assert_latched_and_held(b: Bench, trial_id: int, rows: int, steps: tuple[int, int],
                                  motion: list[p.HostMessage], refused_before: int) -> str:
    done = await b.manager.wait_trial(trial_id, timeout_s=20)
    assert done.state == "aborted" and done.reason.startswith("e-stop"), done.reason
    assert "restart" in done.reason and "no homing" in done.reason
    status = b.manager.estop.status()
    assert status["latched"] and status["source"] == "restart", status
    await b.clock.sleep(5.0)  # 5 s of twin time: nothing moves by itself
    # Nothing the daemon sent after the restart moved the rig: a MOVE it wrote before it had
    # read the restart (the runner's next step) was refused by the firmware as unarmed.
    refused = b.twin.driver.firmware.counters.refused_unarmed - refused_before
    assert len(motion) == refused and refused <= 1, (motion, refused)
    assert b.twin.world.actuator_steps() == steps
    assert [r.index for r in b.store.rows(trial_id)] == list(range(rows))
    return str(status["detail"])


async def test_a_brown_out_with_the_port_open_latches_on_its_reset_event(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        record = b.manager.submit(SPEC)
        await wait_rows(b, record.id, 12)
        motion = spy_on_motion(b.twin)
        refused = b.twin.driver.firmware.counters.refused_unarmed
        b.twin.opener.reset_firmware("brownout")
        steps = b.twin.world.actuator_steps()
        rows = b.store.row_count(record.id)
        detail = await assert_latched_and_held(b, record.id, rows, steps, motion, refused)
        assert "after a brown-out (BOR)" in detail
        # The last sample's count, and the target of the MOVE it was on when it restarted.
        pulled = re.search(r"pulled by A (\d+)(?:\.\.(\d+))? / B 0 steps", detail)
        assert pulled is not None, detail
        low, high = int(pulled.group(1)), int(pulled.group(2) or pulled.group(1))
        assert 0 < low <= steps[0] <= high, (steps, detail)
        assert b.link.counters.resets_counts_restarted == 1
        assert b.link.counters.reconnects == 0  # the port stayed open


async def test_a_replugged_usb_powered_board_latches_on_the_counts_of_its_first_sample(
        tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        queued = b.manager.submit(SPEC)
        behind = b.manager.submit(SPEC)
        await wait_rows(b, queued.id, 12)
        b.twin.opener.unplug()
        await wait_state(b, queued.id, "paused")
        steps = b.twin.world.actuator_steps()
        rows = b.store.row_count(queued.id)
        motion = spy_on_motion(b.twin)
        refused = b.twin.driver.firmware.counters.refused_unarmed
        b.twin.opener.replug()  # power-on, then EXT_KEPT as the link opens the port
        detail = await assert_latched_and_held(b, queued.id, rows, steps, motion, refused)
        assert motion == []  # the first sample's counts are read before anything is sent
        # The last sample it had, before the MOVE in flight ran on to its target.
        jump = re.search(r"EXT_KEPT\), from A (\d+) / B 0 to A 0 / B 0 steps", detail)
        assert jump is not None and 0 < int(jump.group(1)) <= steps[0], detail
        assert b.manager.trial(behind.id).state == "paused"  # held, not started
        b.manager.estop.reset("test")
        await asyncio.sleep(0.2)
        assert motion == [] and b.manager.trial(behind.id).state == "paused"


async def test_without_auto_resume_the_trial_waiting_for_resume_is_aborted_too(
        tmp_path: Path) -> None:
    async with bench(tmp_path, config=RunnerConfig(auto_resume=False,
                                                   link_backoff_s=0.02)) as b:
        record = b.manager.submit(SPEC)
        await wait_rows(b, record.id, 12)
        b.twin.opener.unplug()
        await wait_state(b, record.id, "paused")
        steps = b.twin.world.actuator_steps()
        rows = b.store.row_count(record.id)
        motion = spy_on_motion(b.twin)
        refused = b.twin.driver.firmware.counters.refused_unarmed
        b.twin.opener.replug()
        await assert_latched_and_held(b, record.id, rows, steps, motion, refused)
        assert motion == []


async def wait_encoders(b: Bench, counts: tuple[int, int], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while True:
            s = b.link.latest_sample
            if s is not None and (s.el, s.er) == counts:
                return
            await asyncio.sleep(0.02)


async def test_racks_in_and_a_replug_latch_only_when_the_encoders_were_not_kept(
        tmp_path: Path) -> None:
    # Between trials, tendons slack, the sensors slid in by hand: a board with its own supply
    # keeps the racks' counts through the reconnect; a USB-powered one starts them at 0 with
    # the racks still in, and every depth it reports is then from a new zero.
    async with bench(tmp_path) as b:
        b.twin.world.move_rack_by_hand("B", 1500)
        counts = b.twin.world.encoder_counts()
        await wait_encoders(b, counts)
        motion = spy_on_motion(b.twin)
        b.twin.opener.unplug()
        await asyncio.sleep(0.3)
        b.twin.opener.replug("dtr")
        await b.link.wait_connected(5.0)
        await wait_encoders(b, counts)
        await asyncio.sleep(0.2)
        assert not b.manager.estop.engaged
        b.twin.opener.unplug()
        await asyncio.sleep(0.3)
        b.twin.opener.replug("power")
        await b.link.wait_connected(5.0)
        await wait_encoders(b, (0, 0))
        status = b.manager.estop.status()
        assert status["latched"] and status["source"] == "restart", status
        detail = str(status["detail"])
        assert "rack encoders restarted at 0" in detail, detail
        assert f"L {counts[0]} / R {counts[1]}" in detail, detail
        assert motion == []
