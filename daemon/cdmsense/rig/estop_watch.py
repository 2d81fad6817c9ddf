"""Latch the daemon's e-stop when the rig reports one: ``EVT ESTOP`` / ``EVT WATCHDOG``, or the
e-stop or watchdog flag rising in the samples (a backup for an EVT line lost to line noise).

The watch listens synchronously, in the rig link's own dispatch of each line: the latch is
engaged (and the running trial cancelled, and the link's interlock closed) before any other
task can send another motion command. A MOVE the daemon sent before it heard of the e-stop may
still reach the firmware, which would clear its e-stop and move (protocol v1: a MOVE clears it):
so for every e-stop the daemon did not send itself, it sends a STOP of its own.

The flags are read as edges within one connection: the first sample after (re)connecting only
sets the baseline, and a flag that stays set after a reset (the firmware clears it at the next
MOVE) does not latch again.

The rig answers every STOP with ``EVT ESTOP,host`` and the e-stop flag rising in its next
sample. For a STOP the daemon sent (``RigLink.stops_sent``) that answer is its own e-stop's echo,
not a new e-stop: a reset that reached the daemon before the echo (a script's STOP then reset,
a few ms apart) is not undone by it. Only that order is an echo: the latch engaged, then the
STOP written (every STOP the daemon sends follows an engagement), then the reset, then the
answer, within :data:`ECHO_WINDOW_S` of the STOP. The answer to a STOP written through the link
with the latch left open, or written after the reset, still latches it: the firmware's stop is
never forgotten by the daemon and lifted by its next MOVE. ``EVT ESTOP,input`` (the rig's
contact) always latches.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Protocol

from cdmsense.estop import EStopLatch, LatchEvent, cause_of_device_event
from cdmsense.protocol import FLAG_ESTOP, FLAG_WATCHDOG, Sample

log = logging.getLogger(__name__)

STOP_TIMEOUT_S = 2.0
# How long after a STOP its echo is expected: the next sample at the slowest rate (1 Hz), and
# some; an echo that never came (the STOP was lost) is forgotten after it.
ECHO_WINDOW_S = 2.0
# How long before its STOP the latch's engagement may come (it engages, then the STOP is sent).
ENGAGED_BEFORE_STOP_S = 1.0
HOST_STOP_EVENT = "ESTOP host"


class LinkEventLike(Protocol):
    """A rig link event as the watches read it (``LinkEvent``, or a test's)."""

    @property
    def kind(self) -> str: ...

    @property
    def detail(self) -> str: ...


class WatchedRig(Protocol):
    """What the watch needs of the rig link (``RigLink`` satisfies it)."""

    def add_listener(self, *, on_event: Callable[[LinkEventLike], None] | None = None,
                     on_sample: Callable[[Sample], None] | None = None) -> Callable[[], None]: ...

    async def stop(self) -> None: ...


class EStopWatch:
    """:meth:`attach` for the daemon's lifetime, :meth:`detach` (awaited) at the end.

    It engages ``latch`` and never clears it.
    """

    def __init__(self, rig: WatchedRig, latch: EStopLatch) -> None:
        self.rig = rig
        self.latch = latch
        self._last_flags: int | None = None
        # STOPs of the daemon's whose EVT ESTOP,host has come back, and whose flag was seen
        # (those sent before this watch are not expected back)
        self._event_echoes = self._flag_echoes = int(getattr(rig, "stops_sent", 0))
        self._engaged_at: float | None = None
        self._reset_at: float | None = None
        self._stops: set[asyncio.Task[None]] = set()
        self._detach: list[Callable[[], None]] = []

    def attach(self) -> None:
        self._detach = [self.rig.add_listener(on_event=self.on_event, on_sample=self.on_sample),
                        self.latch.subscribe(self._on_latch)]

    async def detach(self) -> None:
        for undo in self._detach:
            undo()
        self._detach = []
        pending = set(self._stops)
        if pending:  # let a STOP in flight finish (bounded): it is the one thing that must
            _, late = await asyncio.wait(pending, timeout=STOP_TIMEOUT_S)
            for task in late:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    def on_event(self, event: LinkEventLike) -> None:
        if event.kind in ("connected", "lost", "firmware_reset"):
            self._last_flags = None  # a new session: its first sample is the baseline
        elif event.kind == "device_event":
            cause = cause_of_device_event(event.detail)
            if cause is None:
                return
            if event.detail == HOST_STOP_EVENT and self._echo_due(self._event_echoes):
                self._event_echoes += 1
                log.debug("e-stop: EVT %s is the rig's answer to the daemon's STOP", event.detail)
                return
            self.latch.engage(*cause)

    def _echo_due(self, echoes_seen: int) -> bool:
        """Whether a STOP the daemon sent recently has not had this echo yet (a rig that
        does not count its STOPs, a test's, never expects one)."""
        sent = int(getattr(self.rig, "stops_sent", 0))
        at = getattr(self.rig, "stop_sent_at", None)
        if at is None or time.monotonic() - float(at) > ECHO_WINDOW_S:
            # an echo that never came: forgotten
            self._event_echoes = max(self._event_echoes, sent)
            self._flag_echoes = max(self._flag_echoes, sent)
            return False
        if echoes_seen >= sent:
            return False
        if self.latch.engaged:
            return True  # latched still: the answer has nothing to undo
        engaged, reset = self._engaged_at, self._reset_at
        if engaged is None or reset is None:
            return False
        stop = float(at)
        return stop - ENGAGED_BEFORE_STOP_S <= engaged <= stop <= reset

    def on_sample(self, sample: Sample) -> None:
        last, self._last_flags = self._last_flags, sample.flags
        if last is None:
            return
        rising = sample.flags & ~last
        if rising & FLAG_ESTOP and not self._echo_due(self._flag_echoes):
            self.latch.engage("firmware", "the rig's samples report an e-stop (flag bit 1)")
        if sample.flags & FLAG_ESTOP:  # one flag answers every STOP sent before it
            self._flag_echoes = int(getattr(self.rig, "stops_sent", 0))
        if rising & FLAG_WATCHDOG:
            self.latch.engage("watchdog", "the rig's samples report a watchdog stop (flag bit 2)")

    def _on_latch(self, event: LatchEvent) -> None:
        # When (monotonic, as the link's stop_sent_at) the latch last engaged and was reset:
        # only engage, STOP, reset, in that order, makes the rig's answer an echo (_echo_due).
        if event.kind == "engaged":
            self._engaged_at = time.monotonic()
        elif event.kind == "reset":
            self._reset_at = time.monotonic()
        engagement = event.engagement
        if event.kind != "engaged" or engagement is None or engagement.source in (
                "rest", "dashboard"):
            return  # POST /api/rig/stop sends its own STOP
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:  # engaged from outside the loop: nothing to send it with
            return
        task = loop.create_task(self._stop(), name="estop-watch-stop")
        self._stops.add(task)
        task.add_done_callback(self._stops.discard)

    async def _stop(self) -> None:
        try:
            await self.rig.stop()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the link is down, say: the firmware stopped by itself
            log.warning("e-stop: could not send the daemon's own STOP to the rig: %s", exc)
