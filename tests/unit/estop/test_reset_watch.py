"""The reset watch's rule (rig/reset_watch.py): a rig that restarted without its actuator counts
while a tendon was pulled latches the e-stop; a restart that kept them does not."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from cdmsense.estop import EStopLatch
from cdmsense.protocol import Sample
from cdmsense.rig.reset_watch import ResetWatch, counts_lost


@dataclass
class Event:
    kind: str
    detail: str = ""


@dataclass
class FakeRig:
    move_targets: dict[str, tuple[int, int]] = field(default_factory=dict)
    on_event: Callable[[Event], None] | None = None
    on_sample: Callable[[Sample], None] | None = None

    def add_listener(self, *, on_event: Callable[[Event], None] | None = None,
                     on_sample: Callable[[Sample], None] | None = None) -> Callable[[], None]:
        self.on_event, self.on_sample = on_event, on_sample
        return lambda: None

    def event(self, kind: str, detail: str = "") -> None:
        assert self.on_event is not None
        self.on_event(Event(kind, detail))

    def sample(self, ma: int, mb: int = 0, seq: int = 0, el: int = 0, er: int = 0) -> None:
        assert self.on_sample is not None
        self.on_sample(Sample(seq, 0, 500.0, 500.0, el, er, ma, mb, 0))


@pytest.fixture
def rig_and_latch() -> tuple[FakeRig, EStopLatch]:
    rig, latch = FakeRig(), EStopLatch()
    ResetWatch(rig, latch).attach()
    return rig, latch


@pytest.mark.parametrize(("detail", "lost"), [
    ("EXT_KEPT", False), ("WDT_KEPT", False), ("NONE_KEPT", False), ("POR", True), ("BOR", True),
    ("WDT", True), ("EXT", True), ("NONE", True), ("boot", True)])
def test_a_detail_without_kept_means_the_counts_restarted(detail: str, lost: bool) -> None:
    assert counts_lost(detail) is lost


def test_a_power_on_reset_with_a_tendon_pulled_latches_naming_the_counts(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.move_targets["A"] = (7, 1440)
    rig.sample(1440)
    rig.event("lost", "port closed")
    assert not latch.engaged
    rig.event("device_event", "RESET POR")
    assert latch.engaged
    status = latch.status()
    assert status["source"] == "restart"
    assert "power-on (POR)" in status["detail"] and "A 1440 / B 0" in status["detail"]
    assert "slacken them by hand" in status["detail"]
    rig.sample(0)  # the sample after it: the same restart, not a second record
    assert latch.repeats_total == 0


def test_an_older_twins_boot_detail_latches_too(rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.sample(300, 20)
    rig.event("firmware_reset", "CDMSense-Twin")
    rig.event("device_event", "RESET boot")
    assert latch.engaged and "A 300 / B 20" in latch.status()["detail"]


def test_a_kept_reset_whose_counts_carry_on_does_not_latch(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.move_targets["A"] = (3, 1440)
    rig.sample(700)  # on its way to 1440 when the cable went
    rig.event("lost")
    rig.event("device_event", "RESET EXT_KEPT")
    rig.sample(1100)  # the move ran on while the host was away: within 700..1440
    assert not latch.engaged


def test_kept_zeros_after_a_lost_power_on_banner_latch(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    """A USB-powered board: the POR banner went out before the port was open; the host's open
    reset it again (EXT_KEPT), keeping the zeros."""
    rig, latch = rig_and_latch
    rig.move_targets["A"] = (3, 1440)
    rig.sample(1440)
    rig.event("lost")
    rig.event("device_event", "RESET EXT_KEPT")
    assert not latch.engaged
    rig.sample(0)
    assert latch.engaged
    detail = latch.status()["detail"]
    assert "from A 1440 / B 0 to A 0 / B 0" in detail and "EXT_KEPT" in detail


def test_a_hello_with_no_reset_event_is_judged_by_the_next_samples_counts(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.sample(500)
    rig.event("firmware_reset", "cdm_rig")
    rig.sample(500)  # counts kept: a HELLO alone is no evidence
    assert not latch.engaged
    rig.event("lost")
    rig.sample(0)
    assert latch.engaged and "no EVT RESET came with it" in latch.status()["detail"]


def test_the_first_connection_and_a_restart_with_slack_tendons_never_latch(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.event("device_event", "RESET POR")  # the rig's power-up: the daemon knows no counts
    rig.sample(0)
    rig.event("lost")
    rig.event("device_event", "RESET POR")  # both tendons were at 0: its 0 is where they are
    rig.sample(0)
    assert not latch.engaged


def test_a_sample_within_a_session_never_latches(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.sample(0)
    rig.sample(1440)  # counts move while connected: that is what samples are for
    rig.sample(3)
    assert not latch.engaged


def test_a_restart_spends_the_targets_of_the_moves_before_it(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.move_targets["A"] = (3, 1440)
    rig.sample(1440)
    rig.event("lost")
    rig.event("device_event", "RESET POR")
    rig.sample(0)
    latch.reset("operator, the tendon slackened by hand")
    # The old MOVE's 1440 no longer bounds where A may be: a jump to 900 across the next
    # reconnect is not explained by it.
    rig.event("lost")
    rig.sample(900)
    assert latch.engaged


def test_a_zero_after_a_reconnect_latches_even_with_a_move_to_0_in_flight(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    """A board that finished the MOVE to 0 and one that lost its counts both read 0."""
    rig, latch = rig_and_latch
    rig.move_targets["A"] = (9, 0)
    rig.sample(500)
    rig.event("lost")
    rig.sample(0)
    assert latch.engaged and "A 0..500" in latch.status()["detail"]


def test_a_zero_the_daemon_last_knew_is_no_jump(rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.move_targets["A"] = (9, 10)  # the trial's first step, from 0
    rig.sample(0)
    rig.event("lost")
    rig.sample(0)
    assert not latch.engaged  # unseen if the board lost its counts meanwhile (docs/protocol.md)


# --- the rack encoders: the rig firmware zeroes them on every boot, a kept one included


@pytest.mark.parametrize("detail", ["EXT_KEPT", "WDT_KEPT", None])
def test_encoders_read_0_after_a_restart_with_the_racks_in_latch_naming_their_counts(
        rig_and_latch: tuple[FakeRig, EStopLatch], detail: str | None) -> None:
    rig, latch = rig_and_latch
    rig.sample(0, el=1500, er=1480)
    rig.event("lost")
    if detail is not None:
        rig.event("device_event", f"RESET {detail}")
    rig.sample(0, el=0, er=0, seq=1)
    assert latch.engaged
    cause = latch.status()["detail"]
    assert "rack encoders restarted at 0" in cause and "L 1500 / R 1480" in cause, cause
    assert "HOME" in cause and "ZERO" in cause


def test_a_power_on_reset_names_the_tendons_and_the_racks(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.sample(900, el=1500, er=1500)
    rig.event("device_event", "RESET POR")
    assert latch.engaged
    cause = latch.status()["detail"]
    assert "A 900" in cause and "L 1500 / R 1500" in cause, cause


def test_racks_at_their_zero_or_encoders_kept_never_latch(
        rig_and_latch: tuple[FakeRig, EStopLatch]) -> None:
    rig, latch = rig_and_latch
    rig.sample(0, el=20, er=-20)  # within 25 counts (0.5 mm) of the zero: nothing to lose
    rig.event("lost")
    rig.sample(0, el=0, er=0, seq=1)
    assert not latch.engaged
    rig.sample(0, el=1500, er=1500, seq=2)  # within a session: a SLIDE, not a restart
    rig.event("lost")
    rig.sample(0, el=1500, er=1500, seq=3)  # a rig that kept its encoders
    assert not latch.engaged
    rig.sample(0, el=0, er=0, seq=4)  # within a session a rack may be ZEROed or HOMEd
    assert not latch.engaged
