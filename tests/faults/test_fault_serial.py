"""Serial faults during a whole trial, on the twin through the real RigLink, runner and store.

- a firmware reset mid-trial (on a real pseudo-terminal): HELLO again, the sequence restarts;
- 5 % garbage lines and 5 % bad-CRC lines added to the device's stream for a whole trial;
- the host going silent (its bytes no longer reach the firmware): the watchdog stops the motors.

Each trial's rows are compared with a clean run of the same twin seed: the same steps, and the
same readings within the twin's noise.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from cdmsense.bus import Hub
from cdmsense.clock import MonotonicClock
from cdmsense.rig.link import RigLink
from cdmsense.rig.serial_port import SerialPortOpener
from cdmsense.sim.inprocess import InProcessTwin
from cdmsense.sim.service import build_pty_twin
from cdmsense.store import Store
from cdmsense.store.records import TrialRow
from cdmsense.trials import RunnerConfig, TrialManager, TrialSpec
from support.injection import FaultyOpener, assert_rows_match
from support.twin import SCALE, bench, link_timing, twin_params

SEED = 11
SPEC = TrialSpec(section=2, direction="positive", max_steps=200, increment=10, settle_s=0.1,
                 samples_per_step=5, frames_per_step=0)  # 41 rows
# Two clean runs of one seed differ by the ADC noise (0.75 LSB a sample, 5 averaged) and by
# where in the sensors' creep each sample falls; a redone step settles again from a stopped
# motor. 6 LSB of 1023 is far below any real fault (a lost or shifted row moves R by 10s).
ADC_TOL = 6.0
# Slower motors than the default 400 steps/s, so that a fault can be put in mid-MOVE.
SPEED = 40.0


@contextlib.asynccontextmanager
async def trial_bench(tmp_path: Path, wrap: Any = None, *, scale: float = SCALE,
                      params: Any = None, config: RunnerConfig | None = None
                      ) -> AsyncIterator[tuple[InProcessTwin, RigLink, Store, TrialManager, Hub]]:
    params = params or twin_params(SEED, actuator_speed_steps_s=SPEED)
    async with bench(tmp_path, scale=scale, params=params, config=config, wrap=wrap) as b:
        yield b.twin, b.link, b.store, b.manager, b.hub


async def clean_rows(tmp_path: Path, spec: TrialSpec = SPEC) -> list[TrialRow]:
    async with trial_bench(tmp_path) as (_, link, store, manager, _hub):
        record = manager.submit(spec)
        done = await manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed", done.reason
        assert link.counters.bad_crc == link.counters.unparseable == 0
        return store.rows(record.id)


async def test_garbage_and_bad_crc_lines_through_a_whole_trial(tmp_path: Path) -> None:
    reference = await clean_rows(tmp_path / "clean")
    faulty: list[FaultyOpener] = []

    def wrap(opener: Any) -> FaultyOpener:
        faulty.append(FaultyOpener(opener, garbage=0.05, bad_crc=0.05, seed=3))
        return faulty[0]

    async with trial_bench(tmp_path / "noisy", wrap) as (_, link, store, manager, _hub):
        record = manager.submit(SPEC)
        done = await manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed", done.reason
        rows = store.rows(record.id)
        injected = faulty[0]
        counters = link.counters
        # What was added is exactly what the link counted and skipped, and nothing else broke.
        assert injected.garbage_added > 0.03 * injected.lines
        assert injected.bad_crc_added > 0.03 * injected.lines
        assert counters.unparseable == injected.garbage_added
        assert counters.bad_crc == injected.bad_crc_added
        assert counters.seq_gaps == 0 and counters.reconnects == 0
        assert counters.command_timeouts == 0
    assert all(r.n_samples == SPEC.samples_per_step for r in rows)
    assert_rows_match(rows, reference, adc_tol=ADC_TOL)


@pytest.mark.serial  # a 50x twin clock: a worker beside it drops UART bytes (a seq gap)
async def test_a_firmware_reset_mid_trial_on_a_pty_redoes_the_step_it_was_on(
        tmp_path: Path) -> None:
    reference = await clean_rows(tmp_path / "clean")
    scale = 50.0
    clock = MonotonicClock(scale)
    twin = build_pty_twin(tmp_path / "rig.tty",
                          twin_params(SEED, actuator_speed_steps_s=SPEED), clock)
    twin.open()
    twin_task = asyncio.create_task(twin.run(), name="pty-twin")
    assert twin.link is not None
    link = RigLink(SerialPortOpener(str(twin.link)), link_timing(scale))
    link_task = asyncio.create_task(link.run(), name="rig-link")
    store = Store.open(tmp_path)
    hub = Hub()
    events = hub.subscribe(8192)
    manager = TrialManager(store, link, hub=hub, clock=clock,
                           config=RunnerConfig(link_backoff_s=0.02))
    try:
        await link.wait_connected(5)
        await manager.start()
        record = manager.submit(SPEC)
        async with asyncio.timeout(20):
            while store.row_count(record.id) < 15 or not twin.driver.firmware.world.moving:
                await asyncio.sleep(0.001)
        seq_before = link.latest_sample.seq if link.latest_sample else 0
        twin.reset_firmware()
        async with asyncio.timeout(5):
            while link.counters.firmware_resets == 0:
                await asyncio.sleep(0.002)
        done = await manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed", done.reason
        rows = store.rows(record.id)
        assert link.counters.firmware_resets == 1
        assert link.counters.reconnects == 0  # the port stayed open: a reboot, not a replug
        assert link.counters.seq_gaps == 0  # HELLO restarts the sequence, not a gap
        assert link.latest_sample is not None and link.latest_sample.seq < seq_before + 400
        transitions = [(e["state"], e["event"]) for e in
                       (events.get_nowait() for _ in range(events.pending()))
                       if e["topic"] == "trial.state"]
        assert ("paused", "link_lost") in transitions and ("running", "resume") in transitions
    finally:
        events.close()
        await manager.stop()
        for task in (link_task, twin_task):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        store.close()
    assert_rows_match(rows, reference, adc_tol=ADC_TOL)


@pytest.mark.serial
@pytest.mark.slow
async def test_a_silent_host_trips_the_firmware_watchdog_which_stops_the_actuators(
        tmp_path: Path) -> None:
    # 2 s of twin time at x10 is 0.2 s here: long enough for the heartbeat while all is well.
    scale = 10.0
    faulty: list[FaultyOpener] = []

    def wrap(opener: Any) -> FaultyOpener:
        faulty.append(FaultyOpener(opener))
        return faulty[0]

    # Slow motors (25 steps/s): each 100-step MOVE takes 4 s of twin time, twice the watchdog's
    # 2 s, so the host falls silent in the middle of one and the watchdog ends it.
    spec = TrialSpec(section=1, direction="positive", max_steps=300, increment=100,
                     settle_s=0.1, samples_per_step=2, frames_per_step=0)
    config = RunnerConfig(link_backoff_s=0.02, move_timeout_s=2.0, move_retries=0,
                          return_timeout_s=1.0)
    params = dataclasses.replace(twin_params(SEED), watchdog_s=2.0, actuator_speed_steps_s=25.0)
    async with trial_bench(tmp_path, wrap, scale=scale, config=config, params=params) as (
            twin, link, store, manager, _hub):
        link.timing = link_timing(40.0)  # PING every 12.5 ms: the watchdog never trips by itself
        record = manager.submit(spec)
        async with asyncio.timeout(20):  # two rows in, and a MOVE under way
            while not (store.row_count(record.id) >= 2 and twin.world.moving
                       and twin.world.actuator_steps()[0] % 100 < 30):
                await asyncio.sleep(0.001)
        faulty[0].host_silent = True
        silent_at = twin.firmware._clock.now()
        async with asyncio.timeout(5):
            while not twin.firmware.flags & 4:
                await asyncio.sleep(0.002)
        tripped_after_s = twin.firmware._clock.now() - silent_at
        stopped_at = twin.world.actuator_steps()
        await asyncio.sleep(0.3)  # 3 s of twin time: a motor still driven would move 1200 steps
        assert twin.world.actuator_steps() == stopped_at and not twin.world.moving
        # The watchdog counts from the last host line, which may have gone out up to one PING
        # period (12.5 ms real = 0.125 s of twin time) before we marked the host silent.
        assert 2.0 - 0.13 <= tripped_after_s < 3.0
        assert stopped_at[0] % 100 != 0  # stopped between two steps' targets
        sample = link.latest_sample
        assert sample is not None and sample.watchdog_tripped and not sample.moving
        # The daemon sees the trip (EVT WATCHDOG, or the flag in the samples): a watchdog stop
        # is an e-stop. The daemon latches, the trial ends aborted with its rows kept, and
        # nothing drives the actuator home by itself.
        done = await manager.wait_trial(record.id, timeout_s=20)
        assert done.state == "aborted" and done.reason.startswith("e-stop"), done.reason
        assert "watchdog" in done.reason and "no homing" in done.reason
        assert manager.estop.engaged and manager.estop.status()["source"] == "watchdog"
        kept = store.row_count(record.id)
        assert kept >= 2
        assert [r.index for r in store.rows(record.id)] == list(range(kept))
        assert link.counters.device_events >= 1
        # The host speaks again and the operator resets the latch: the next line clears the
        # firmware's watchdog and motion works.
        faulty[0].host_silent = False
        assert twin.world.actuator_steps() == stopped_at
        manager.estop.reset("test")
        await link.move("A", 0, timeout_s=10)
        assert twin.world.actuator_steps() == (0, 0) and not twin.firmware.flags & 4
