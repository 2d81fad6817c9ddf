"""The rig link against a scripted protocol peer on a real pseudo-terminal.

The peer here is written from DESIGN §3 by hand, not with the twin: it checks that the link
follows the protocol (HELLO handshake, ids, ACK/DONE) and survives garbage and bad CRCs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

import pytest

from cdmsense import protocol as p
from cdmsense.rig.errors import CommandRejected, CommandTimeout
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.serial_port import SerialPortOpener
from support.scripted_peer import FAST, ScriptedPeer


@pytest.fixture
async def peer() -> AsyncIterator[ScriptedPeer]:
    peer = ScriptedPeer()
    yield peer
    peer.close()


@pytest.fixture
async def link(peer: ScriptedPeer) -> AsyncIterator[RigLink]:
    link = RigLink(SerialPortOpener(peer.path), FAST)
    task = asyncio.create_task(link.run())
    yield link
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


async def handshake(peer: ScriptedPeer, link: RigLink, caps: tuple[str, ...] = ()) -> None:
    await peer.expect(p.HelloRequest)
    peer.send(p.encode(p.Hello("scripted", "0.1", 1, caps)))
    await link.wait_connected(2.0)


async def test_link_asks_for_hello_and_connects(peer: ScriptedPeer, link: RigLink) -> None:
    assert not link.connected
    await handshake(peer, link)
    assert link.hello == p.Hello("scripted", "0.1", 1, ())
    assert link.status()["connected"] is True


async def test_move_waits_for_ack_then_done(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    mover = asyncio.create_task(link.move("A", 720, timeout_s=2.0))
    move = await peer.expect(p.Move)
    assert isinstance(move, p.Move) and move.actuator == "A" and move.target == 720
    peer.send(p.encode(p.Ack(move.id, True)))
    await asyncio.sleep(0.05)
    assert not mover.done(), "the move must wait for DONE"
    peer.send(p.encode(p.Done(move.id)))
    await asyncio.wait_for(mover, 1.0)


async def test_err_ack_raises_with_reason(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    mover = asyncio.create_task(link.move("B", 100))
    move = await peer.expect(p.Move)
    peer.send(p.encode(p.Ack(move.id, False, "limit switch")))  # type: ignore[attr-defined]
    with pytest.raises(CommandRejected, match="limit switch"):
        await mover


async def test_missing_ack_times_out_with_a_clear_error(peer: ScriptedPeer,
                                                        link: RigLink) -> None:
    await handshake(peer, link)
    with pytest.raises(CommandTimeout, match="no ACK for ZERO"):
        await link.zero()
    assert link.counters.command_timeouts == 1


async def test_bounds_checked_before_sending(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    with pytest.raises(ValueError, match=r"outside 0\.\.1440"):
        await link.move("A", 1441)
    assert link.counters.commands_sent == 0


async def test_estop_event_ends_the_wait_for_done(peer: ScriptedPeer, link: RigLink) -> None:
    from cdmsense.rig.errors import MotionInterrupted

    await handshake(peer, link)
    mover = asyncio.create_task(link.move("A", 1440))
    move = await peer.expect(p.Move)
    peer.send(p.encode(p.Ack(move.id, True)))  # type: ignore[attr-defined]
    peer.send(p.encode(p.Event("ESTOP", "button")))
    with pytest.raises(MotionInterrupted, match="ESTOP"):
        await mover


async def test_garbage_and_bad_crc_are_counted_not_fatal(peer: ScriptedPeer,
                                                         link: RigLink) -> None:
    await handshake(peer, link)
    good = [p.encode(p.Sample(i, i * 50, 500 + i, 400, 0, 0, 0, 0, 0)) for i in range(10)]
    bad_crc = bytearray(p.encode(p.Sample(99, 0, 1, 1, 0, 0, 0, 0, 0)))
    bad_crc[3] ^= 0x01
    stream = b"".join([good[0], b"\x00\xff garbage\n", good[1], bytes(bad_crc), good[2],
                       p.frame("S,not,a,sample"), *good[3:]])
    peer.send(stream)
    async with asyncio.timeout(2):
        while link.counters.samples < 10:
            await asyncio.sleep(0.02)
    assert link.counters.bad_crc == 1
    assert link.counters.unparseable == 2
    assert link.counters.seq_gaps == 0
    assert link.latest_sample is not None and link.latest_sample.seq == 9
    assert link.connected


async def test_sequence_gaps_are_counted(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    for seq in (0, 1, 2, 5, 6, 10):
        peer.send(p.encode(p.Sample(seq, 0, 1, 1, 0, 0, 0, 0, 0)))
    async with asyncio.timeout(2):
        while link.counters.samples < 6:
            await asyncio.sleep(0.02)
    assert link.counters.seq_gaps == 2
    assert link.counters.samples_missed == 2 + 3


async def test_unsolicited_hello_is_a_firmware_reset(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    peer.send(p.encode(p.Sample(41, 0, 1, 1, 0, 0, 0, 0, 0)))
    peer.send(p.encode(p.Hello("scripted", "0.1", 1, ())))
    peer.send(p.encode(p.Sample(0, 0, 1, 1, 0, 0, 0, 0, 0)))
    async with asyncio.timeout(2):
        while link.counters.samples < 2:
            await asyncio.sleep(0.02)
    assert link.counters.firmware_resets == 1
    assert link.counters.seq_gaps == 0, "a restart resets the sequence, it is not a gap"


async def test_heartbeat_pings_flow(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    await peer.expect(p.Ping, timeout_s=1.0)


async def test_silent_device_is_dropped_and_retried(peer: ScriptedPeer, link: RigLink) -> None:
    await handshake(peer, link)
    # Say nothing more: after stale_after_s the link must give up and ask for HELLO again.
    await peer.expect(p.HelloRequest, timeout_s=4.0)
    assert not link.connected
    assert "silent" in link.last_error


HANDSHAKE = LinkTiming(hello_timeout_s=0.3, hello_retry_s=0.1, ack_timeout_s=0.5,
                       ping_interval_s=0.2, stale_after_s=2.0, backoff_initial_s=0.05,
                       backoff_max_s=0.1)


async def _run_link(peer: ScriptedPeer, seconds: float) -> RigLink:
    link = RigLink(SerialPortOpener(peer.path), HANDSHAKE)
    task = asyncio.create_task(link.run())
    await asyncio.sleep(seconds)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return link


async def test_a_port_that_never_says_hello_is_logged_once_and_shown(
        peer: ScriptedPeer, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cdmsense.rig.link")
    link = await _run_link(peer, 1.5)  # several handshakes of 0.3 s each
    lines = [r.getMessage() for r in caplog.records if "no HELLO" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "port open, no HELLO in 0.3 s" in lines[0]
    shown = link.status()["handshake"]
    assert shown == {"problem": "no_hello", "message": str(link.handshake_problem)}
    assert not link.connected


async def test_another_protocol_version_is_logged_once_and_shown(
        peer: ScriptedPeer, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cdmsense.rig.link")

    async def answer_hello() -> None:
        while True:
            await peer.expect(p.HelloRequest, timeout_s=5)
            peer.send(p.encode(p.Hello("future-rig", "9.0", 2)))

    answering = asyncio.create_task(answer_hello())
    try:
        link = await _run_link(peer, 1.5)
    finally:
        answering.cancel()
        with contextlib.suppress(asyncio.CancelledError, TimeoutError):
            await answering
    lines = [r.getMessage() for r in caplog.records if "protocol version" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "protocol version 2, expected 1" in lines[0]
    status = link.status()
    assert status["handshake"] == {"problem": "protocol",
                                   "message": str(link.handshake_problem)}
    assert not link.connected


async def test_the_problem_clears_once_a_rig_connects(peer: ScriptedPeer, link: RigLink
                                                      ) -> None:
    await peer.expect(p.HelloRequest)
    peer.send(p.encode(p.Hello("cdm-rig", "1.0", 1)))
    await link.wait_connected(5)
    assert link.status()["handshake"] is None
