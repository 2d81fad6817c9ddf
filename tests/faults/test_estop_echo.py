"""The rig's answer to the daemon's own STOP is not a new e-stop; every other one is.

The firmware answers every STOP with ``EVT ESTOP,host`` and its e-stop flag rising in the next
sample. When the operator's reset reaches the daemon before that answer (a script's STOP then
reset, 3 ms apart), the answer latched the daemon again as a ``firmware`` e-stop, undoing the
reset. A STOP from another host, the rig's contact and a flag rising with no STOP of the
daemon's outstanding still latch. (From outside, on the real daemon:
``test_estop_races_daemon.py``.)
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

import pytest

from cdmsense.estop import EStopLatch
from cdmsense.protocol import FLAG_ESTOP, Sample
from cdmsense.rig import estop_watch
from cdmsense.rig.estop_watch import EStopWatch
from cdmsense.rig.link import LinkEvent


class CountingRig:
    """The watch's view of a rig link that counts the STOPs it writes, as ``RigLink`` does."""

    def __init__(self) -> None:
        self.hooks: list[tuple[object, object]] = []
        self.stops_sent = 0
        self.stop_sent_at: float | None = None

    def add_listener(self, *, on_event: object = None, on_sample: object = None) -> object:
        self.hooks.append((on_event, on_sample))
        return self.hooks.clear

    async def stop(self) -> None:
        self.stops_sent += 1
        self.stop_sent_at = time.monotonic()

    def event(self, detail: str) -> None:
        for on_event, _ in self.hooks:
            on_event(LinkEvent("device_event", detail))  # type: ignore[operator]

    def sample(self, seq: int, flags: int) -> None:
        for _, on_sample in self.hooks:
            on_sample(Sample(seq, seq * 50, 500.0, 500.0, 0, 0, 0, 0, flags))  # type: ignore[operator]


Watched = tuple[CountingRig, EStopLatch]


@pytest.fixture
async def watched() -> AsyncIterator[Watched]:
    """A rig and a latch with the e-stop watch attached between them, detached afterwards."""
    rig, latch = CountingRig(), EStopLatch()
    watch = EStopWatch(rig, latch)  # type: ignore[arg-type]
    watch.attach()
    try:
        yield rig, latch
    finally:
        await watch.detach()


async def test_the_answer_to_the_daemons_stop_does_not_undo_a_reset(watched: Watched) -> None:
    rig, latch = watched
    rig.sample(1, 0)
    latch.engage("rest", "POST /api/rig/stop")
    await rig.stop()  # what the route does next
    latch.reset("operator")  # before the rig's answer
    rig.event("ESTOP host")
    rig.sample(2, FLAG_ESTOP)
    assert not latch.engaged, latch.status()
    # A STOP from another host afterwards: latched, although the flag is still up.
    rig.event("ESTOP host")
    assert latch.status()["source"] == "firmware"
    latch.reset("operator")
    # The rig's contact always latches, whatever STOP was sent.
    latch.engage("rest", "POST /api/rig/stop")
    await rig.stop()
    latch.reset("operator")
    rig.event("ESTOP input")
    assert latch.status()["detail"] == "EVT ESTOP input from the rig"
    await asyncio.sleep(0)  # the watch's own STOP for that e-stop goes out
    latch.reset("operator")
    rig.event("ESTOP host")  # ...and its answer comes back after the reset: nothing new
    rig.sample(3, FLAG_ESTOP)
    assert not latch.engaged
    # A flag rising again (a MOVE cleared it) with no STOP outstanding latches.
    rig.sample(4, 0)
    rig.sample(5, FLAG_ESTOP)
    assert latch.status()["source"] == "firmware"


async def test_an_answer_that_never_came_is_forgotten(watched: Watched) -> None:
    rig, latch = watched
    await rig.stop()  # lost on the way: no answer
    assert rig.stop_sent_at is not None
    rig.stop_sent_at -= estop_watch.ECHO_WINDOW_S + 1  # long ago
    rig.event("ESTOP host")  # a STOP from another host, later
    assert latch.status()["source"] == "firmware"


async def test_a_stop_sent_with_the_latch_open_is_answered_by_a_latch(watched: Watched) -> None:
    """Every STOP the daemon sends comes after an engagement of the latch. One that did not
    (written through the link by other code, or by a test), or one written after the reset, is
    not the echo of an e-stop: its answer latches, or the firmware's stop would be lifted by
    the daemon's next MOVE."""
    rig, latch = watched
    rig.sample(1, 0)
    await rig.stop()
    rig.event("ESTOP host")
    assert latch.status()["source"] == "firmware"
    latch.reset("operator")
    await rig.stop()
    rig.sample(2, FLAG_ESTOP)
    assert latch.engaged and latch.status()["source"] == "firmware"


async def test_a_stop_written_after_the_reset_is_answered_by_a_latch(watched: Watched) -> None:
    rig, latch = watched
    rig.sample(1, 0)
    latch.engage("rest", "POST /api/rig/stop")
    latch.reset("operator")
    await rig.stop()  # a STOP written after the reset: the rig is stopped again
    rig.event("ESTOP host")
    assert latch.engaged and latch.status()["source"] == "firmware"
