"""The link and firmware with the ``arm`` capability (docs/protocol.md, "Resets"): the link sends
ARM before the first motion after each HELLO or EVT RESET, only to firmware that announces it,
and takes a motion the firmware refuses as unarmed for a restart, latching the e-stop when the
restart itself went unheard and a tendon may be pulled."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import pytest

from cdmsense import protocol as p
from cdmsense.estop import EStopLatch
from cdmsense.rig.errors import InterruptCause, MotionInterrupted
from cdmsense.rig.link import RigLink
from cdmsense.rig.reset_watch import ResetWatch
from cdmsense.rig.serial_port import SerialPortOpener
from support.scripted_peer import FAST, ScriptedPeer


@pytest.fixture
async def peer() -> AsyncIterator[ScriptedPeer]:
    peer = ScriptedPeer()
    yield peer
    peer.close()


@contextlib.asynccontextmanager
async def linked(peer: ScriptedPeer, caps: tuple[str, ...]) -> AsyncIterator[RigLink]:
    link = RigLink(SerialPortOpener(peer.path), FAST)
    task = asyncio.create_task(link.run())
    try:
        await peer.expect(p.HelloRequest)
        peer.send(p.encode(p.Hello("scripted", "0.1", 1, caps)))
        await link.wait_connected(2.0)
        yield link
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def sample(seq: int, ma: int) -> bytes:
    return p.encode(p.Sample(seq, seq * 50, 500.0, 500.0, 0, 0, ma, 0, 0))


async def heard(link: RigLink, ma: int) -> None:
    async with asyncio.timeout(2.0):
        while link.latest_sample is None or link.latest_sample.ma != ma:
            await asyncio.sleep(0.01)


async def next_command(peer: ScriptedPeer) -> p.HostMessage:
    """The next host line that is not a PING (answered, as a rig does)."""
    while True:
        message = await peer.expect(object)
        if isinstance(message, p.Ping):
            peer.send(p.encode(p.Ack(message.id, True)))
            continue
        return message


async def moved(peer: ScriptedPeer, link: RigLink, target: int, *, arm_first: bool) -> None:
    mover = asyncio.create_task(link.move("A", target, wait=False))
    first = await next_command(peer)
    if arm_first:
        assert isinstance(first, p.Arm), first
        peer.send(p.encode(p.Ack(first.id, True)))
        first = await next_command(peer)
    assert isinstance(first, p.Move) and first.target == target, first
    peer.send(p.encode(p.Ack(first.id, True)))
    await asyncio.wait_for(mover, 2.0)


async def test_the_link_arms_before_the_first_motion_after_each_restart(
        peer: ScriptedPeer) -> None:
    async with linked(peer, ("arm",)) as link:
        peer.send(sample(0, 0))
        await heard(link, 0)
        await moved(peer, link, 100, arm_first=True)  # the session's first motion
        await moved(peer, link, 200, arm_first=False)  # armed already
        peer.send(p.encode(p.Hello("scripted", "0.1", 1, ("arm",)))
                  + p.encode(p.Event("RESET", "EXT_KEPT")) + sample(0, 200))
        async with asyncio.timeout(2.0):
            while link.counters.firmware_resets == 0:
                await asyncio.sleep(0.01)
        await heard(link, 200)
        await moved(peer, link, 300, arm_first=True)


async def test_firmware_without_the_capability_gets_no_arm(peer: ScriptedPeer) -> None:
    async with linked(peer, ("slide",)) as link:
        peer.send(sample(0, 0))
        await heard(link, 0)
        await moved(peer, link, 100, arm_first=False)


async def test_a_motion_refused_as_unarmed_is_an_unheard_restart_and_latches(
        peer: ScriptedPeer) -> None:
    latch = EStopLatch()
    async with linked(peer, ("arm",)) as link:
        ResetWatch(link, latch).attach()
        peer.send(sample(0, 0))
        await heard(link, 0)
        await moved(peer, link, 600, arm_first=True)
        peer.send(sample(1, 600))
        await heard(link, 600)
        # The rig browned out and both its HELLO and its EVT RESET were lost on the wire.
        mover = asyncio.create_task(link.move("A", 700, wait=False))
        move = await next_command(peer)
        assert isinstance(move, p.Move)
        peer.send(p.encode(p.Ack(move.id, False, p.UNARMED_REASON)))
        with pytest.raises(MotionInterrupted) as refused:
            await asyncio.wait_for(mover, 2.0)
        assert refused.value.cause is InterruptCause.RESET
        assert link.counters.firmware_resets == 1
        status = latch.status()
        assert status["latched"] and status["source"] == "restart", status
        assert "unheard" in str(status["detail"]) and "A 600" in str(status["detail"])


async def test_a_refusal_that_comes_before_the_next_arms_ack_is_the_restart_already_heard(
        peer: ScriptedPeer) -> None:
    # A MOVE written as the rig browned out is refused after the restart's HELLO and EVT RESET,
    # and can be refused after a later motion's ARM was written (the rig read the MOVE first):
    # the same restart, counted once; the later motion goes once its ARM is answered.
    async with linked(peer, ("arm",)) as link:
        peer.send(sample(0, 0))
        await heard(link, 0)
        await moved(peer, link, 0, arm_first=True)
        stale = asyncio.create_task(link.move("A", 40, wait=False))
        written = await next_command(peer)
        assert isinstance(written, p.Move) and written.target == 40
        peer.send(p.encode(p.Hello("scripted", "0.1", 1, ("arm",)))
                  + p.encode(p.Event("RESET", "BOR")) + sample(0, 0))
        async with asyncio.timeout(2.0):
            while link.counters.firmware_resets == 0:
                await asyncio.sleep(0.01)
        assert await link.wait_counts_heard(2.0)
        later = asyncio.create_task(link.move("B", 30, wait=False))
        arm = await next_command(peer)
        assert isinstance(arm, p.Arm)
        peer.send(p.encode(p.Ack(written.id, False, p.UNARMED_REASON)))
        with pytest.raises(MotionInterrupted):
            await asyncio.wait_for(stale, 2.0)
        peer.send(p.encode(p.Ack(arm.id, True)))
        move = await next_command(peer)
        assert isinstance(move, p.Move) and move.actuator == "B"
        peer.send(p.encode(p.Ack(move.id, True)))
        await asyncio.wait_for(later, 2.0)
        assert link.counters.firmware_resets == 1
