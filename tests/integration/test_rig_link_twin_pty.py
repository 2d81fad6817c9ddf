"""The rig link against the twin's firmware on a real pseudo-terminal, in one event loop."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from cdmsense.clock import MonotonicClock
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.serial_port import SerialPortOpener
from cdmsense.sim.params import TwinParams
from cdmsense.sim.pty import PtyTwin
from cdmsense.sim.service import build_pty_twin

pytestmark = pytest.mark.serial

TIMING = LinkTiming(backoff_initial_s=0.05, backoff_max_s=0.5)


@pytest.fixture
async def twin(tmp_path: Path) -> AsyncIterator[PtyTwin]:
    twin = build_pty_twin(tmp_path / "rig.tty", TwinParams(), MonotonicClock())
    twin.open()
    task = asyncio.create_task(twin.run(), name="twin")
    yield twin
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


@pytest.fixture
async def link(twin: PtyTwin) -> AsyncIterator[RigLink]:
    assert twin.link is not None
    link = RigLink(SerialPortOpener(str(twin.link)), TIMING)
    task = asyncio.create_task(link.run(), name="link")
    await link.wait_connected(5)
    yield link
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


async def test_move_to_720_reaches_done(link: RigLink) -> None:
    started = time.monotonic()
    await link.move("A", 720, timeout_s=10)
    took_s = time.monotonic() - started
    assert link.latest_sample is not None
    await asyncio.sleep(0.1)
    assert link.latest_sample.ma == 720
    assert 0.5 < took_s < 5, "finite actuator speed: 720 steps take a while"


async def test_samples_arrive_at_the_set_rate(link: RigLink) -> None:
    await link.set_rate(100)
    with link.subscribe_samples() as sub:
        first = await sub.get()
        count, last = 0, first
        async with asyncio.timeout(5):
            while count < 100:
                last = await sub.get()
                count += 1
    device_s = (last.t_ms - first.t_ms) / 1000
    assert device_s == pytest.approx(1.0, abs=0.02)
    assert last.seq - first.seq == 100
    assert link.counters.seq_gaps == 0


async def test_unplug_and_replug_reconnects_within_3_s(twin: PtyTwin, link: RigLink) -> None:
    assert link.counters.connects == 1
    twin.unplug()
    async with asyncio.timeout(3):
        while link.connected:
            await asyncio.sleep(0.01)
    await asyncio.sleep(0.3)  # a cable stays out for a moment
    replugged = time.monotonic()
    twin.replug()
    await link.wait_connected(3)
    assert time.monotonic() - replugged < 3
    assert link.counters.reconnects == 1
    assert link.counters.connects == 2
    # And it works after the reconnection.
    await link.move("B", 50, timeout_s=5)


async def test_firmware_reset_is_seen_and_counted(twin: PtyTwin, link: RigLink) -> None:
    await asyncio.sleep(0.2)
    twin.reset_firmware()
    async with asyncio.timeout(2):
        while link.counters.firmware_resets == 0:
            await asyncio.sleep(0.01)
    await asyncio.sleep(0.2)
    assert link.connected
    assert link.counters.seq_gaps == 0


async def test_watchdog_trips_when_the_host_goes_silent(tmp_path: Path) -> None:
    # A host that connects, arms the rig after its power-up, starts a long move and then says
    # nothing: the firmware stops.
    twin = build_pty_twin(tmp_path / "w.tty", TwinParams(), MonotonicClock(scale=4.0))
    twin.open()
    task = asyncio.create_task(twin.run())
    try:
        import serial

        assert twin.link is not None
        from cdmsense import protocol as p

        port = serial.Serial(str(twin.link), 115200, timeout=0.1)
        try:
            port.write(p.encode(p.Arm(2)) + p.encode(p.Move(1, "A", 1440)))
            await asyncio.sleep(1.5)  # 6 s of twin time
            seen = b""
            while chunk := port.read(4096):
                seen += chunk
            decoded = p.LineDecoder().feed(seen)
            assert p.Event("WATCHDOG", "silent") in decoded
            samples = [m for m in decoded if isinstance(m, p.Sample)]
            assert samples[-1].watchdog_tripped and not samples[-1].moving
            assert 0 < samples[-1].ma < 1440
        finally:
            port.close()
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
