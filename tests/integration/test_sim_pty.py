"""The twin behind a real pseudo-terminal, opened with pyserial like the daemon's serial port."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import serial

from cdmsense import protocol as p
from cdmsense.clock import MonotonicClock
from cdmsense.sim.driver import cancel_and_wait
from cdmsense.sim.params import TwinParams
from cdmsense.sim.pty import PtyTwin
from cdmsense.sim.service import build_pty_twin, run_sim_rig

pytestmark = pytest.mark.timeout(30)


@contextlib.asynccontextmanager
async def running_twin(link: Path, scale: float = 1.0) -> AsyncIterator[PtyTwin]:
    twin = build_pty_twin(link, TwinParams(), MonotonicClock(scale=scale))
    task = asyncio.create_task(twin.run(), name="pty-twin")
    try:
        for _ in range(100):
            if twin.plugged:
                break
            await asyncio.sleep(0.01)
        yield twin
    finally:
        await cancel_and_wait(task)


def read_lines(ser: serial.Serial, seconds: float, until: p.DeviceMessage | None = None,
               ) -> list[p.DeviceMessage]:
    """Read and decode for ``seconds`` (or until ``until`` arrives); runs in a thread."""
    decoder = p.LineDecoder(direction="device")
    got: list[p.DeviceMessage] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for item in decoder.feed(ser.read(4096)):
            assert not isinstance(item, p.LineError), item
            assert not isinstance(item, p.HostMessage)
            got.append(item)
            if until is not None and item == until:
                return got
    return got


@pytest.mark.serial
async def test_hello_and_samples_at_20_hz_then_move_ack_done(tmp_path: Path) -> None:
    link = tmp_path / "rig.tty"
    async with running_twin(link) as twin:
        assert link.is_symlink() and os.readlink(link) == twin.path
        ser = serial.Serial(str(link), 115200, timeout=0.05)
        try:
            ser.write(p.encode(p.HelloRequest()))
            got = await asyncio.to_thread(read_lines, ser, 1.0)
            assert twin.driver.firmware.hello() in got
            samples = [m for m in got if isinstance(m, p.Sample)]
            assert 16 <= len(samples) <= 22
            assert {b.t_ms - a.t_ms for a, b in itertools.pairwise(samples)} == {50}
            assert [s.seq for s in samples] == list(range(samples[0].seq,
                                                          samples[0].seq + len(samples)))

            ser.write(p.encode(p.Move(41, "A", 100)))
            got = await asyncio.to_thread(read_lines, ser, 2.0, p.Done(41))
            assert p.Ack(41, True) in got and got[-1] == p.Done(41)
            moving = [m for m in got if isinstance(m, p.Sample) and m.moving]
            assert moving and 0 < moving[0].ma <= 100
        finally:
            ser.close()
    assert not link.exists() and not link.is_symlink()  # cleaned up on cancellation


async def test_unplug_fails_the_reader_and_replug_repoints_the_link(tmp_path: Path) -> None:
    link = tmp_path / "rig.tty"
    async with running_twin(link) as twin:
        ser = serial.Serial(str(link), 115200, timeout=0.05)
        try:
            assert await asyncio.to_thread(read_lines, ser, 0.3)
            twin.unplug()
            assert not link.is_symlink()
            with pytest.raises((serial.SerialException, OSError)):
                await asyncio.to_thread(read_lines, ser, 1.0)
        finally:
            ser.close()
        with pytest.raises((serial.SerialException, OSError)):
            serial.Serial(str(link), 115200, timeout=0.05)

        new_path = twin.replug()
        assert os.readlink(link) == new_path
        ser = serial.Serial(str(link), 115200, timeout=0.05)
        try:
            ser.write(p.encode(p.Ping(5)))
            got = await asyncio.to_thread(read_lines, ser, 0.5)
            assert p.Ack(5, True) in got
            samples = [m for m in got if isinstance(m, p.Sample)]
            # The firmware rebooted on replug: its sequence restarted.
            assert samples and samples[0].seq < 30
        finally:
            ser.close()


async def test_output_is_dropped_not_blocked_when_nobody_reads(tmp_path: Path) -> None:
    link = tmp_path / "rig.tty"
    async with running_twin(link, scale=10.0) as twin:
        ser = serial.Serial(str(link), 115200, timeout=0.05)
        try:
            ser.write(p.encode(p.Rate(1, 200)))
            for _ in range(60):  # 2000 samples/s of real time: the pty fills within seconds
                await asyncio.sleep(0.05)
                if twin.tx_dropped_bytes:
                    break
            assert twin.tx_dropped_bytes > 0
            # The loop kept running: the twin still answers once we read again.
            ser.reset_input_buffer()
            ser.write(p.encode(p.Ping(9)))
            got = await asyncio.to_thread(read_lines, ser, 2.0, p.Ack(9, True))
            assert got[-1] == p.Ack(9, True)
        finally:
            ser.close()


async def test_daemon_closing_its_side_does_not_disturb_the_twin(tmp_path: Path) -> None:
    link = tmp_path / "rig.tty"
    async with running_twin(link) as twin:
        for i in range(3):
            ser = serial.Serial(str(link), 115200, timeout=0.05)
            try:
                ser.write(p.encode(p.Ping(i)))
                got = await asyncio.to_thread(read_lines, ser, 1.0, p.Ack(i, True))
                assert got[-1] == p.Ack(i, True)
            finally:
                ser.close()
        assert twin.read_errors == 0


async def test_run_sim_rig_announces_the_pty_and_cleans_up(tmp_path: Path) -> None:
    link = tmp_path / "sub" / "rig.tty"
    said: list[str] = []
    task = asyncio.create_task(run_sim_rig(link, TwinParams(seed=3), announce=said.append))
    try:
        for _ in range(100):
            if said:
                break
            await asyncio.sleep(0.01)
        assert said and os.readlink(link) in said[0] and str(link) in said[0]
    finally:
        await cancel_and_wait(task)
    assert not link.is_symlink()


async def test_refuses_to_replace_a_regular_file(tmp_path: Path) -> None:
    link = tmp_path / "precious"
    link.write_text("keep me")
    twin = build_pty_twin(link, TwinParams(), MonotonicClock())
    with pytest.raises(FileExistsError):
        twin.open()
    assert link.read_text() == "keep me"
