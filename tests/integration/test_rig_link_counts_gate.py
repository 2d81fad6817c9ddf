"""After a restart of a rig it has heard before, the link sends no motion until the first sample
since has been read (its counts decide whether the rig kept them: rig/reset_watch.py), and gives
up with the link down when none comes within ``stale_after_s``."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import pytest

from cdmsense import protocol as p
from cdmsense.rig.errors import LinkDown
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.serial_port import SerialPortOpener
from support.scripted_peer import FAST, ScriptedPeer


async def handshake(peer: ScriptedPeer, link: RigLink) -> None:
    await peer.expect(p.HelloRequest)
    peer.send(p.encode(p.Hello("scripted", "0.1", 1, ())))
    await link.wait_connected(2.0)


@pytest.fixture
async def peer() -> AsyncIterator[ScriptedPeer]:
    peer = ScriptedPeer()
    yield peer
    peer.close()


async def running(peer: ScriptedPeer, timing: LinkTiming) -> tuple[RigLink, asyncio.Task[None]]:
    link = RigLink(SerialPortOpener(peer.path), timing)
    return link, asyncio.create_task(link.run())


async def stopped(task: asyncio.Task[None]) -> None:
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


def sample(seq: int, ma: int) -> bytes:
    return p.encode(p.Sample(seq, seq * 50, 500.0, 500.0, 0, 0, ma, 0, 0))


async def restarted_under_us(peer: ScriptedPeer, link: RigLink) -> None:
    """Handshake, one sample at A = 100 steps, then a HELLO as from a board that restarted,
    until the link has counted that restart."""
    await handshake(peer, link)
    peer.send(sample(0, 100))
    async with asyncio.timeout(2.0):
        while link.latest_sample is None:
            await asyncio.sleep(0.01)
    peer.send(p.encode(p.Hello("scripted", "0.1", 1, ())))
    async with asyncio.timeout(2.0):
        while link.counters.firmware_resets == 0:
            await asyncio.sleep(0.01)


async def test_a_move_after_a_restart_waits_for_the_first_sample(peer: ScriptedPeer) -> None:
    link, task = await running(peer, FAST)
    try:
        await restarted_under_us(peer, link)
        mover = asyncio.create_task(link.move("A", 200, wait=False))
        with pytest.raises(TimeoutError):
            await peer.expect(p.Move, timeout_s=0.4)
        assert not mover.done()
        peer.send(sample(0, 100))
        move = await peer.expect(p.Move)
        assert isinstance(move, p.Move) and move.target == 200
        peer.send(p.encode(p.Ack(move.id, True)))
        await asyncio.wait_for(mover, 2.0)
        assert link.move_targets["A"] == (move.id, 200)
    finally:
        await stopped(task)


async def test_no_sample_after_a_restart_fails_the_move_with_the_link_down(
        peer: ScriptedPeer) -> None:
    timing = LinkTiming(hello_timeout_s=2.0, hello_retry_s=0.2, ack_timeout_s=0.5,
                        ping_interval_s=0.1, stale_after_s=0.6, backoff_initial_s=0.05,
                        backoff_max_s=0.2)
    link, task = await running(peer, timing)
    try:
        await restarted_under_us(peer, link)

        async def answer_pings() -> None:  # the rig talks (the link stays up), but no sample
            while True:
                ping = await peer.expect(p.Ping, timeout_s=5.0)
                peer.send(p.encode(p.Ack(ping.id, True)))  # type: ignore[attr-defined]

        pinger = asyncio.create_task(answer_pings())
        try:
            with pytest.raises(LinkDown, match="actuator counts are unknown"):
                await link.move("A", 200, wait=False)
        finally:
            await stopped(pinger)  # type: ignore[arg-type]
    finally:
        await stopped(task)
