"""The daemon's RigLink (pyserial-asyncio) against the real firmware in the loop on its pty."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import pytest

from cdmsense.rig.errors import CommandRejected, MotionInterrupted
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.serial_port import SerialPortOpener
from support.firmware_sil import SilRig

pytestmark = pytest.mark.serial

TIMING = LinkTiming(backoff_initial_s=0.05, backoff_max_s=0.5)


@pytest.fixture
async def link(sil_rig_pty: str) -> AsyncIterator[RigLink]:
    link = RigLink(SerialPortOpener(sil_rig_pty), TIMING)
    task = asyncio.create_task(link.run(), name="rig-link")
    await link.wait_connected(5)
    yield link
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


async def test_rig_link_moves_the_firmware_and_sees_clean_samples(
    link: RigLink, sil_rig: SilRig
) -> None:
    assert link.hello is not None and link.hello.name == "cdm_rig" and link.hello.protocol == 1
    await link.set_rate(50)
    await link.move("A", 200, timeout_s=5)
    await link.move("B", 80, timeout_s=5)
    await asyncio.sleep(0.1)
    assert link.latest_sample is not None
    assert (link.latest_sample.ma, link.latest_sample.mb) == (200, 80)
    assert sil_rig.steps()["A"] == 200 and sil_rig.steps()["B"] == 80
    await link.zero()
    with pytest.raises(CommandRejected):
        await link.slide("L", 100)  # no slide capability in this build
    # STOP interrupts a move in progress, and the link says so.
    move = asyncio.create_task(link.move("A", 1440, timeout_s=10))
    await asyncio.sleep(0.3)
    await link.stop()
    with pytest.raises(MotionInterrupted):
        await move
    await asyncio.sleep(0.1)
    assert link.latest_sample.estopped
    counters = link.counters
    assert counters.bad_crc == 0 and counters.unparseable == 0
    assert counters.seq_gaps == 0 and counters.samples > 20
