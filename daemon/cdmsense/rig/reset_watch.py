"""Latch the daemon's e-stop when the rig restarts without its actuator or encoder counts.

The rig firmware keeps the two actuator step counts (ma, mb) through an external reset (DTR as
the host opens the port, the reset button) and says so: ``EVT RESET,EXT_KEPT``. A power-on or
brown-out reset (the USB cable of a USB-powered Arduino pulled and plugged back), or a kept copy
that did not survive, starts them at 0 with the tendons still pulled, and says ``EVT RESET,POR``
(``BOR``, ``WDT``, ``EXT``, ``NONE``: no ``_KEPT``). A MOVE to a trial's next target would then
pull a tendon by the old count plus the new one. So, with nothing moved:

1. ``EVT RESET`` whose detail does not end in ``_KEPT`` (an older twin's ``boot`` included), while
   the daemon last knew a tendon away from 0 (its last sampled count, or the target of a MOVE in
   flight), latches the e-stop, naming the cause and the counts to slacken by hand.
2. The first sample after a reconnect or a restart (an unsolicited HELLO) must carry counts the
   rig could have reached: per actuator between its last sampled count and the target of the
   latest MOVE (a move in flight runs on, or is stopped by the watchdog, while the host is away),
   and not 0 unless it was 0 (0 is what a rig that lost its counts reads). Any other count
   latches too. This catches what the RESET event alone cannot: a USB-powered
   board's power-on banner is sent before the host has the port open and is lost, and the host's
   opening of the port then resets it again, externally: ``EVT RESET,EXT_KEPT``, keeping the
   zeros the power-on reset started from. A HELLO with no RESET event after it proves nothing by
   itself; the counts of the sample after it decide.

3. The rack encoders: the rig firmware keeps their counts in the same copy (``_KEPT``), but a
   restart without it, or firmware from before the encoders joined the copy (which zeroed them
   on every boot), starts them at 0 while the racks stay where they were. A trial resumed then
   would record its depths, and SLIDE, from a new zero. So the first sample after a
   reconnect or a restart that reads an encoder at 0 where the daemon last knew it more than
   :data:`ENCODER_LOST_MIN_COUNTS` away latches too, naming the racks' last counts: the operator
   brings them back to their zero (HOME, or by hand to the base and ZERO) before resetting. A
   HOME that finished during the outage reads 0 as well: the same latch, the safe side.

A daemon that has not yet heard a sample knows no counts: the first connection (the rig's
power-up) never latches. Counts that moved while the daemon was away for another reason (a
joystick jog during the outage) latch as well: the daemon cannot tell them from lost ones, and
the operator, who can, resets the latch.

The watch listens synchronously, in the rig link's own dispatch (as :mod:`estop_watch` does): the
latch is engaged before the link lets anything wait on the sample move (``RigLink`` holds motion
after a reconnect until the first sample has been dispatched). It engages the latch and never
clears it; the latch is the one source of truth of what may move.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Protocol

from cdmsense.estop import EStopLatch
from cdmsense.protocol import Sample
from cdmsense.rig.estop_watch import LinkEventLike

log = logging.getLogger(__name__)

KEPT_SUFFIX = "_KEPT"
ACTUATORS = ("A", "B")
# What each reset cause the rig firmware names (MCUSR's flags, rig.cpp) means, in words.
CAUSE_WORDS = {
    "POR": "from power-on (POR)",
    "BOR": "after a brown-out (BOR)",
    "WDT": "from its watchdog (WDT) and its kept counts were damaged",
    "EXT": "from an external reset (EXT) and its kept counts were damaged",
    "NONE": "for an unknown cause (NONE) and its kept counts were damaged",
    # rig/link.py's UNHEARD_RESET: the firmware refused a motion as unarmed
    "UNHEARD": ("without keeping its counts, unheard (its HELLO and EVT RESET were lost; it "
                "refused a motion as unarmed)"),
}
# An encoder read 0 after a restart is lost only if the daemon last knew it further away than
# this (0.5 mm at the default 0.02 mm per count, the trials' slide tolerance): a rack that close
# to its zero has lost nothing a depth would show.
ENCODER_LOST_MIN_COUNTS = 25
SIDES = ("L", "R")
REZERO = ("bring the racks back to their zero (HOME them, or slide them by hand to the base and "
          "ZERO) before resetting the latch: until then every depth the rig reports is from a "
          "new zero")
SLACKEN = ("slacken them by hand to 0 (the CDM straight) before resetting the latch: the rig "
           "now counts 0 there")


class WatchedRig(Protocol):
    """What the watch needs of the rig link (``RigLink`` satisfies it; its ``move_targets``,
    actuator to (MOVE id, target), is read when there: a rig without it bounds no move)."""

    def add_listener(self, *, on_event: Callable[[LinkEventLike], None] | None = None,
                     on_sample: Callable[[Sample], None] | None = None) -> Callable[[], None]: ...


def counts_lost(detail: str) -> bool:
    """Whether an ``EVT RESET`` detail says the actuator counts restarted at 0."""
    return not detail.strip().upper().endswith(KEPT_SUFFIX)


def restart_words(detail: str) -> str:
    name = detail.strip().upper()
    return CAUSE_WORDS.get(name, f"without keeping its counts (EVT RESET,{detail.strip()})")


class ResetWatch:
    """:meth:`attach` for the daemon's lifetime, :meth:`detach` at the end."""

    def __init__(self, rig: WatchedRig, latch: EStopLatch) -> None:
        self.rig = rig
        self.latch = latch
        self._last: dict[str, int] | None = None  # the last sampled counts (None: never heard)
        self._last_encoders: dict[str, int] | None = None  # the same for the rack encoders
        self._checking = False  # a reconnect or a restart: the next sample is checked
        self._reset_detail = ""  # the EVT RESET detail heard since then
        self._latched_restart = False  # this restart latched already (once is the record)
        # MOVEs whose targets meant counts that are gone (a restart at 0 came after them)
        self._spent: set[int] = set()
        self.latched_total = 0  # restarts this watch latched for (the latch counts by source)
        self._detach: Callable[[], None] | None = None

    def attach(self) -> None:
        self._detach = self.rig.add_listener(on_event=self.on_event, on_sample=self.on_sample)

    def detach(self) -> None:
        if self._detach is not None:
            self._detach()
            self._detach = None

    # --- the rule -----------------------------------------------------------------------------

    def on_event(self, event: LinkEventLike) -> None:
        if event.kind in ("lost", "firmware_reset"):
            self._checking = True
            self._reset_detail = ""
            self._latched_restart = False
        elif event.kind == "device_event" and event.detail.upper().startswith("RESET"):
            detail = event.detail[len("RESET"):].strip()
            self._checking = True
            self._reset_detail = detail
            if counts_lost(detail) and self._last is not None:
                pulled = self._pulled()
                self._spend_targets()
                if pulled:
                    self._latched_restart = True
                    racks = self._racks_away()
                    also = (f"; its rack encoders restarted at 0 too, with the racks at {racks} "
                            f"counts: {REZERO}" if racks else "")
                    self._latch(f"the rig restarted {restart_words(detail)}: its actuator counts "
                                f"restarted at 0 while the tendons may still be pulled by "
                                f"{pulled} steps (the last counts before the restart); "
                                f"{SLACKEN}{also}")

    def on_sample(self, sample: Sample) -> None:
        now = {"A": sample.ma, "B": sample.mb}
        encoders = {"L": sample.el, "R": sample.er}
        last, checking = self._last, self._checking
        last_encoders = self._last_encoders
        self._last, self._checking, self._last_encoders = now, False, encoders
        if not checking or last is None:
            return
        if self._latched_restart:  # the RESET event latched it: its counts are known lost
            self._latched_restart = False
            return
        jumped = [a for a in ACTUATORS if not self._reachable(a, last[a], now[a])]
        if not jumped:
            self._check_encoders(last_encoders, encoders)
            return
        pulled = self._pulled(last)
        self._spend_targets()
        said = (f" (it said EVT RESET,{self._reset_detail})" if self._reset_detail
                else " (no EVT RESET came with it)")
        self._latch(f"the rig's actuator counts changed across a restart or reconnect{said}, "
                    f"from {_counts(last)} to {_counts(now)} steps, more than a MOVE in flight "
                    f"could have moved them: the rig lost its counts (a power-on reset whose own "
                    f"EVT RESET was lost) or the tendons were moved meanwhile; the tendons may "
                    f"still be pulled by {pulled or 'A 0 / B 0'} steps; {SLACKEN}"
                    f"{self._encoders_too(last_encoders, encoders)}")

    def _check_encoders(self, last: Mapping[str, int] | None, now: Mapping[str, int]) -> None:
        if not _encoders_lost(last, now):
            return
        racks = self._racks_away(last)
        said = (f" (it said EVT RESET,{self._reset_detail})" if self._reset_detail
                else " (no EVT RESET came with it)")
        self._latch(f"the rig's rack encoders restarted at 0 across a restart or reconnect{said} "
                    f"while the racks were at {racks} counts: {REZERO}")

    def _encoders_too(self, last: Mapping[str, int] | None, now: Mapping[str, int]) -> str:
        if not _encoders_lost(last, now):
            return ""
        return (f"; its rack encoders restarted at 0 too, with the racks at "
                f"{self._racks_away(last)} counts: {REZERO}")

    def _racks_away(self, last: Mapping[str, int] | None = None) -> str:
        """The racks' last counts in words (``L 1500 / R 1500``), or ``""`` if both were
        within :data:`ENCODER_LOST_MIN_COUNTS` of 0."""
        counts = last if last is not None else self._last_encoders
        if counts is None or all(abs(counts[s]) <= ENCODER_LOST_MIN_COUNTS for s in SIDES):
            return ""
        return " / ".join(f"{s} {counts[s]}" for s in SIDES)

    # --- internals ----------------------------------------------------------------------------

    def _target(self, actuator: str, default: int) -> int:
        """The target of the latest MOVE on ``actuator``, unless a restart spent it."""
        move = self._moves().get(actuator)
        if move is None or move[0] in self._spent:
            return default
        return move[1]

    def _moves(self) -> Mapping[str, tuple[int, int]]:
        moves: Mapping[str, tuple[int, int]] = getattr(self.rig, "move_targets", {})
        return moves

    def _spend_targets(self) -> None:
        self._spent.update(ident for ident, _ in self._moves().values())

    def _reachable(self, actuator: str, last: int, now: int) -> bool:
        if now == 0 and last != 0:
            # 0 is what a rig that lost its counts reads: with a MOVE to (or from) 0 in flight it
            # lies in the span, but which it is, nobody can tell. Safe side: not reachable.
            return False
        target = self._target(actuator, last)
        return min(last, target) <= now <= max(last, target)

    def _pulled(self, last: Mapping[str, int] | None = None) -> str:
        """The tendons' possible pull in words (``A 1440 / B 0``), or ``""`` if both are 0."""
        counts = last if last is not None else self._last
        if counts is None:
            return ""
        spans = []
        for a in ACTUATORS:
            target = self._target(a, counts[a])
            spans.append((a, min(counts[a], target), max(counts[a], target)))
        if all(hi == 0 for _, _, hi in spans):
            return ""
        return " / ".join(f"{a} {lo}" if lo == hi else f"{a} {lo}..{hi}" for a, lo, hi in spans)

    def _latch(self, detail: str) -> None:
        self.latched_total += 1
        log.error("rig restart: %s", detail)
        self.latch.engage("restart", detail)


def _counts(counts: Mapping[str, int]) -> str:
    return " / ".join(f"{a} {counts[a]}" for a in ACTUATORS)


def _encoders_lost(last: Mapping[str, int] | None, now: Mapping[str, int]) -> bool:
    """Whether a rack encoder reads 0 where it was last known further than
    :data:`ENCODER_LOST_MIN_COUNTS` away."""
    return last is not None and any(now[side] == 0 and abs(last[side]) > ENCODER_LOST_MIN_COUNTS
                                    for side in SIDES)
