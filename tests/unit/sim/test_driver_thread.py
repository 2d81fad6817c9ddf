"""The twin's firmware driver stepping in a worker thread: the same bytes, the loop left free.

A twin with external loads steps in a thread (``FirmwareDriver(step_in_thread=True)``, chosen by
``build_pty_twin`` for ``cdmsense serve --rig sim --obstacle ...``). On a manual clock the same
host bytes at the same clock times must give byte-identical output either way, and the steps
must really run off the loop's thread.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

from cdmsense import protocol as p
from cdmsense.clock import ManualClock
from cdmsense.sim.driver import FirmwareDriver, cancel_and_wait
from cdmsense.sim.firmware import TwinFirmware
from cdmsense.sim.params import TwinParams
from cdmsense.sim.service import build_pty_twin
from cdmsense.sim.world import TwinWorld

LOADED = TwinParams.realistic(5, obstacle_mm=(40.0, 80.0, 12.0),
                              actuator_speed_steps_s=1500.0)
# (clock time s, host message): the ARM a host sends after the first power-up, a bend into the
# block, a slide, back, with pings for the watchdog in between.
SCRIPT: list[tuple[float, p.HostMessage]] = [
    (0.1, p.Arm(10)), (0.2, p.Ping(1)), (0.3, p.Move(2, "A", 1440)), (1.2, p.Ping(3)),
    (1.4, p.Slide(4, "B", 400)),
    (2.0, p.Ping(5)), (2.1, p.Move(6, "A", 300)), (2.9, p.Ping(7)), (3.0, p.Move(8, "A", 0)),
    (3.8, p.Ping(9)),
]
END_S = 4.5


async def drive(step_in_thread: bool) -> tuple[bytes, set[str]]:
    """The firmware's whole output for :data:`SCRIPT`, and the threads its steps ran on."""
    clock = ManualClock()
    world = TwinWorld(LOADED, clock)
    driver = FirmwareDriver(TwinFirmware(world, clock, LOADED), clock,
                            step_in_thread=step_in_thread)
    threads: set[str] = set()
    poll = driver.firmware.poll

    def noting_poll() -> bytes:
        threads.add(threading.current_thread().name)
        return poll()

    driver.firmware.poll = noting_poll  # type: ignore[method-assign]
    out = bytearray()
    task = asyncio.create_task(driver.run(out.extend))
    try:
        async with asyncio.timeout(60):
            for due_s, message in [*SCRIPT, (END_S, None)]:
                while clock.now() < due_s:
                    await asyncio.sleep(0)
                if message is not None:
                    driver.feed(p.encode(message))
    finally:
        await cancel_and_wait(task)
    return bytes(out), threads


async def test_stepping_in_a_thread_says_exactly_what_stepping_on_the_loop_says() -> None:
    inline, inline_threads = await drive(step_in_thread=False)
    threaded, worker_threads = await drive(step_in_thread=True)
    assert inline_threads == {threading.current_thread().name}
    assert worker_threads and threading.current_thread().name not in worker_threads
    decoded = list(p.LineDecoder(direction="device").feed(inline))
    # The script really moved the twin and pressed the body on the block.
    assert sum(isinstance(m, p.Done) for m in decoded) >= 4, decoded[-5:]
    assert sum(isinstance(m, p.Sample) for m in decoded) > 50
    assert threaded == inline


async def test_a_reset_while_stepping_in_a_thread_reboots_and_the_twin_answers() -> None:
    clock = ManualClock()
    driver = FirmwareDriver(TwinFirmware(TwinWorld(LOADED, clock), clock, LOADED), clock,
                            step_in_thread=True)
    out = bytearray()
    task = asyncio.create_task(driver.run(out.extend))
    try:
        driver.feed(p.encode(p.Arm(2)) + p.encode(p.Move(1, "A", 1440)))
        async with asyncio.timeout(30):
            while b"DONE" not in out:
                await asyncio.sleep(0)
            resets = driver.firmware.counters.resets
            driver.reset_firmware()
            assert driver.firmware.counters.resets == resets + 1
            out.clear()
            driver.feed(b"")
            while b"HELLO" not in out:
                await asyncio.sleep(0)
    finally:
        await cancel_and_wait(task)


def test_the_daemons_twin_steps_in_a_thread_only_with_loads(tmp_path: Path) -> None:
    clock = ManualClock()
    plain = build_pty_twin(tmp_path / "a.tty", TwinParams.realistic(0), clock)
    blocked = build_pty_twin(tmp_path / "b.tty",
                             TwinParams.realistic(0, obstacle_mm=(40.0, 80.0, 12.0)), clock)
    tipped = build_pty_twin(tmp_path / "c.tty", TwinParams(tip_load_n=(0.0, 0.5)), clock)
    assert not plain.driver.step_in_thread
    assert blocked.driver.step_in_thread and tipped.driver.step_in_thread
