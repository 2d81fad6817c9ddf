"""The twin firmware speaks protocol v1 exactly (DESIGN §3), on a ManualClock."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmsense import protocol as p
from cdmsense.clock import ManualClock
from cdmsense.sim.firmware import TwinFirmware
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld

P = TwinParams()
PING_BASE = 1_000_000  # ids of the keep-alive pings Host.run sends
ARM_ID = 999_999  # the id of the ARM Host.send puts before each command


class Host:
    """Drives a firmware like the daemon would, decoding everything it says. ``arm``: each
    ``send`` starts with an ARM (its ACK left out of what is read), as a host that has heard
    every restart would; the gate after a restart (docs/protocol.md, "Resets") is tested in
    tests/unit/sim/test_twin_reset_causes.py."""

    def __init__(self, params: TwinParams = P, arm: bool = True) -> None:
        self.clock = ManualClock()
        self.world = TwinWorld(params, self.clock)
        self.fw = TwinFirmware(self.world, self.clock, params)
        self.decoder = p.LineDecoder(direction="device")
        self._ping_id = PING_BASE
        self.arm = arm

    def send(self, *messages: p.HostMessage) -> list[p.DeviceMessage]:
        armed = (p.Arm(ARM_ID),) if self.arm else ()
        self.fw.receive(b"".join(p.encode(m) for m in (*armed, *messages)))
        return self.read()

    def send_raw(self, data: bytes) -> list[p.DeviceMessage]:
        self.fw.receive(data)
        return self.read()

    def run(self, seconds: float, keepalive: bool = True) -> list[p.DeviceMessage]:
        """Let ``seconds`` pass; with ``keepalive`` ping every second as the daemon does."""
        if not keepalive:
            self.clock.advance(seconds)
            return self.read()
        out: list[p.DeviceMessage] = []
        left = seconds
        while left > 0:
            chunk = min(1.0, left)
            self.clock.advance(chunk)
            left -= chunk
            out += self.read()
            if left > 0:
                self._ping_id += 1
                out += self.send(p.Ping(self._ping_id))
        return [m for m in out if not (isinstance(m, p.Ack) and m.id >= PING_BASE)]

    def read(self) -> list[p.DeviceMessage]:
        out: list[p.DeviceMessage] = []
        for item in self.decoder.feed(self.fw.poll()):
            assert not isinstance(item, p.LineError), item  # the firmware never sends junk
            assert isinstance(item, p.Hello | p.Sample | p.Ack | p.Done | p.Event)
            if item != p.Ack(ARM_ID, True):
                out.append(item)
        return out


def non_samples(messages: list[p.DeviceMessage]) -> list[p.DeviceMessage]:
    return [m for m in messages if not isinstance(m, p.Sample)]


def samples(messages: list[p.DeviceMessage]) -> list[p.Sample]:
    return [m for m in messages if isinstance(m, p.Sample)]


def test_hello_at_boot_and_on_request_with_caps() -> None:
    host = Host()
    # The first power-up: HELLO, then the reset's cause, as the rig firmware sends them.
    caps = ("slide", "home", "arm")
    assert host.read() == [p.Hello("CDMSense-Twin", "1.0.0", 1, caps), p.Event("RESET", "POR")]
    assert host.send(p.HelloRequest()) == [p.Hello("CDMSense-Twin", "1.0.0", 1, caps)]
    bare = Host(dataclasses.replace(P, slide=False))
    assert bare.read() == [p.Hello("CDMSense-Twin", "1.0.0", 1, ("arm",)),
                           p.Event("RESET", "POR")]
    older = Host(dataclasses.replace(P, arm=False), arm=False)  # firmware from before ARM
    assert older.read()[0] == p.Hello("CDMSense-Twin", "1.0.0", 1, ("slide", "home"))
    assert older.send(p.Arm(4)) == [p.Ack(4, False, "unknown")]


def test_samples_at_20_hz_with_seq_and_device_time() -> None:
    host = Host()
    host.read()
    got = samples(host.run(1.0))
    assert [s.seq for s in got] == list(range(20))
    assert [s.t_ms for s in got] == [50 * (i + 1) for i in range(20)]
    assert all(0 <= s.rl <= 1023 and 0 <= s.rr <= 1023 for s in got)
    assert all(s.flags == 0 and (s.ma, s.mb, s.el, s.er) == (0, 0, 0, 0) for s in got)
    assert host.fw.next_deadline() == pytest.approx(1.05)


def test_rate_changes_the_sample_interval_and_is_bounded() -> None:
    host = Host()
    host.run(0.2)
    assert host.send(p.Rate(3, 100)) == [p.Ack(3, True)]
    got = samples(host.run(0.5))
    assert len(got) == 50
    assert {b.t_ms - a.t_ms for a, b in itertools.pairwise(got)} == {10}
    assert host.send(p.Rate(4, 0)) == [p.Ack(4, False, "range")]
    assert host.send(p.Rate(5, 501)) == [p.Ack(5, False, "range")]
    assert host.send(p.Rate(6, 500))[0] == p.Ack(6, True)
    assert len(samples(host.run(0.1))) == 50


def test_move_is_acked_then_done_after_the_move_time() -> None:
    host = Host()
    host.read()
    assert host.send(p.Move(7, "A", 200)) == [p.Ack(7, True)]
    move_s = 200 / P.actuator_speed_steps_s
    assert host.fw.next_deadline() == pytest.approx(0.05)
    early = host.run(move_s - 0.01)
    assert p.Done(7) not in early
    assert all(s.moving for s in samples(early))
    assert 0 < samples(early)[-1].ma < 200
    assert host.fw.next_deadline() == pytest.approx(move_s)
    late = host.run(0.02)
    assert p.Done(7) in late
    assert samples(host.run(0.1))[-1].ma == 200
    assert not samples(host.run(0.1))[-1].moving


def test_move_bounds_and_move_to_where_it_is() -> None:
    host = Host()
    host.read()
    assert host.send(p.Move(1, "A", 1441)) == [p.Ack(1, False, "range")]
    assert host.send(p.Move(2, "B", -1)) == [p.Ack(2, False, "range")]
    assert host.send(p.Move(3, "B", 0)) == [p.Ack(3, True), p.Done(3)]
    assert host.send(p.Move(4, "A", 1440)) == [p.Ack(4, True)]
    assert p.Done(4) in host.run(1440 / P.actuator_speed_steps_s + 0.01)


def test_superseded_move_never_sends_done() -> None:
    host = Host()
    host.read()
    host.send(p.Move(1, "A", 1000))
    host.run(0.5)
    assert host.send(p.Move(2, "A", 100)) == [p.Ack(2, True)]
    later = non_samples(host.run(5))
    assert later == [p.Done(2)]


def test_stop_always_acked_with_event_and_flag_until_next_move() -> None:
    host = Host()
    host.read()
    host.send(p.Move(1, "A", 1000))
    host.run(0.5)
    assert host.send(p.Stop(2)) == [p.Ack(2, True), p.Event("ESTOP", "host")]
    ma = host.world.actuator_steps()[0]
    later = host.run(3)
    assert p.Done(1) not in later
    assert all(s.estopped and not s.moving and s.ma == ma for s in samples(later))
    # Acknowledged again although nothing moves.
    assert host.send(p.Stop(3)) == [p.Ack(3, True), p.Event("ESTOP", "host")]
    host.send(p.Move(4, "A", ma))
    assert not any(s.estopped for s in samples(host.run(0.2)))


def test_watchdog_after_two_seconds_of_silence_cleared_by_next_line() -> None:
    host = Host()
    host.read()
    host.send(p.Move(1, "A", 1440))
    quiet = host.run(1.9, keepalive=False)
    assert p.Event("WATCHDOG", "silent") not in quiet
    tripped = host.run(0.2, keepalive=False)
    assert p.Event("WATCHDOG", "silent") in tripped
    assert p.Done(1) not in tripped
    ma = host.world.actuator_steps()[0]
    assert ma == pytest.approx(2.0 * P.actuator_speed_steps_s, abs=1)  # stopped at 2 s
    after = samples(host.run(1.0, keepalive=False))
    assert all(s.watchdog_tripped and not s.moving and s.ma == ma for s in after)
    assert host.send(p.Ping(9)) == [p.Ack(9, True)]
    assert not any(s.watchdog_tripped for s in samples(host.run(0.5)))


def test_pings_keep_the_watchdog_quiet() -> None:
    host = Host()
    host.read()
    got: list[p.DeviceMessage] = []
    for i in range(10):
        got += host.run(1.5, keepalive=False)
        got += host.send(p.Ping(i))
    got += host.run(1.0, keepalive=False)
    assert p.Event("WATCHDOG", "silent") not in got
    assert not any(s.watchdog_tripped for s in samples(got))


def test_zero_and_slide_with_done() -> None:
    host = Host()
    host.read()
    target = P.section_depth_counts(2)
    assert host.send(p.Slide(5, "B", target)) == [p.Ack(5, True)]
    got = host.run(target * P.mm_per_count / P.rack_speed_mm_s + 0.05)
    assert p.Done(5) in got
    assert (samples(got)[-1].el, samples(got)[-1].er) == (target, target)
    assert host.send(p.Zero(6)) == [p.Ack(6, True)]
    assert (samples(host.run(0.1))[-1].el, samples(host.run(0.1))[-1].er) == (0, 0)


def test_slide_refused_without_the_capability_and_out_of_range() -> None:
    bare = Host(dataclasses.replace(P, slide=False))
    bare.read()
    assert bare.send(p.Slide(1, "L", 100)) == [p.Ack(1, False, "noslide")]
    host = Host()
    host.read()
    assert host.send(p.Slide(2, "R", p.MAX_RACK_COUNT + 1)) == [p.Ack(2, False, "range")]
    assert host.send(p.Slide(3, "L", p.MIN_RACK_COUNT - 1)) == [p.Ack(3, False, "range")]


def _slide(host: Host, ident: int, side: p.Side, target: int) -> list[p.DeviceMessage]:
    assert host.send(p.Slide(ident, side, target)) == [p.Ack(ident, True)]
    return host.run(P.cdm_length_mm / P.rack_speed_mm_s + 0.5)


def test_slide_back_out_after_zeroing_at_a_non_zero_rack_position() -> None:
    # Issue 17: after ZERO with the racks in at section 3, sliding back out means a negative
    # count, which the twin refused ("range") although the rack can go there.
    host = Host()
    host.read()
    depth = P.section_depth_counts(3)
    assert p.Done(1) in _slide(host, 1, "B", depth)
    assert host.send(p.Zero(2)) == [p.Ack(2, True)]
    got = _slide(host, 3, "B", -depth)
    assert p.Done(3) in got
    assert (samples(got)[-1].el, samples(got)[-1].er) == (-depth, -depth)
    assert host.world.rfs_tip_depth_mm() == pytest.approx((0.0, 0.0), abs=P.mm_per_count)
    # Past the retracted end the channel ends the slide, not the number.
    got = _slide(host, 4, "L", -depth - 500)
    assert p.Event("LIMIT", "L") in got and p.Done(4) not in got


def test_home_returns_the_encoder_reference_after_a_zero_elsewhere() -> None:
    host = Host()
    hello = next(m for m in host.read() if isinstance(m, p.Hello))
    assert "home" in hello.caps and "slide" in hello.caps
    depth = P.section_depth_counts(4)
    _slide(host, 1, "B", depth)
    host.send(p.Zero(2))  # the reference is now section 4, not the CDM base
    assert host.send(p.Home(3, "B")) == [p.Ack(3, True)]
    got = host.run(P.cdm_length_mm / P.rack_speed_mm_s + 0.5)
    assert p.Done(3) in got
    last = samples(got)[-1]
    assert (last.el, last.er) == (0, 0)
    assert last.homed_l and last.homed_r and not last.moving
    assert host.world.rfs_tip_depth_mm() == pytest.approx((0.0, 0.0), abs=1e-9)
    # Counts mean depth from the base again: a section's count puts the tip at its marker.
    _slide(host, 4, "L", depth)
    assert host.world.rfs_tip_depth_mm()[0] == pytest.approx(depth * P.mm_per_count,
                                                             abs=P.mm_per_count)
    assert samples(host.run(0.1))[-1].homed_l  # a SLIDE keeps the reference
    host.send(p.Zero(5))
    flags = samples(host.run(0.1))[-1]
    assert not flags.homed_l and not flags.homed_r  # ZERO moves the reference off the switch


def test_home_one_side_homes_only_that_rack() -> None:
    host = Host()
    host.read()
    depth = P.section_depth_counts(2)
    _slide(host, 1, "B", depth)
    host.send(p.Home(2, "R"))
    got = host.run(P.cdm_length_mm / P.rack_speed_mm_s + 0.5)
    assert p.Done(2) in got
    last = samples(got)[-1]
    assert (last.el, last.er) == (depth, 0) and last.homed_r and not last.homed_l


def test_home_refused_without_switches_and_stopped_by_stop() -> None:
    bare = Host(dataclasses.replace(P, home_switch=False))
    hello = next(m for m in bare.read() if isinstance(m, p.Hello))
    assert "home" not in hello.caps
    assert bare.send(p.Home(1, "B")) == [p.Ack(1, False, "nohome")]
    host = Host()
    host.read()
    _slide(host, 1, "B", P.section_depth_counts(5))
    host.send(p.Home(2, "B"))
    host.run(1.0)
    assert p.Ack(3, True) in host.send(p.Stop(3))
    got = host.run(P.cdm_length_mm / P.rack_speed_mm_s)
    assert p.Done(2) not in got
    last = samples(got)[-1]
    assert not last.homed_l and last.el > 0  # stopped on the way: not homed


def test_slide_to_the_channel_end_while_bent_reports_limit() -> None:
    host = Host()
    host.read()
    # The left channel is on the concave side of A bends: shorter than the straight depth.
    host.send(p.Move(1, "A", 1440))
    host.run(4)
    host.send(p.Slide(2, "L", P.max_depth_counts))
    got = non_samples(host.run(15))
    assert p.Event("LIMIT", "L") in got and p.Done(2) not in got


def test_bad_lines_counted_unknown_commands_with_id_get_err() -> None:
    host = Host()
    host.read()
    good = p.encode(p.Ping(1))
    bad_crc = good.replace(good[-5:-1], b"0000")
    assert host.send_raw(bad_crc + b"garbage\n" + b"$PING,1\n") == []
    assert host.fw.counters.bad_crc_lines == 1
    assert host.fw.counters.malformed_lines == 2
    assert host.send_raw(p.frame("FLY,12,high")) == [p.Ack(12, False, "unknown")]
    assert host.send_raw(p.frame("MOVE,13,C,100")) == [p.Ack(13, False, "badargs")]
    assert host.send_raw(p.frame("FLY")) == []
    assert host.send_raw(good) == [p.Ack(1, True)]


def test_bad_crc_does_not_feed_the_watchdog() -> None:
    host = Host()
    host.read()
    good = p.encode(p.Ping(1))
    assert host.send_raw(good) == [p.Ack(1, True)]  # arms the watchdog, as on the board
    got: list[p.DeviceMessage] = []
    for _ in range(5):
        got += host.run(0.5, keepalive=False)
        host.send_raw(good.replace(good[-5:-1], b"0000"))
    assert p.Event("WATCHDOG", "silent") in got


def test_reset_reboots_seq_hello_and_event() -> None:
    host = Host()
    host.read()
    host.send(p.Rate(1, 100), p.Move(2, "A", 1000))
    host.run(0.5)
    host.fw.reset()
    boot = host.read()
    assert boot == [p.Hello("CDMSense-Twin", "1.0.0", 1, ("slide", "home", "arm")),
                    p.Event("RESET", "EXT_KEPT")]  # the reset button: the counts kept
    after = host.run(0.1)
    assert [s.seq for s in samples(after)] == [0, 1]
    assert [s.t_ms for s in samples(after)] == [50, 100]  # default rate again
    assert p.Done(2) not in after and not samples(after)[-1].moving


def test_seq_wraps_mod_2_32() -> None:
    host = Host()
    host.read()
    host.fw._seq = p.SEQ_MODULUS - 2
    assert [s.seq for s in samples(host.run(0.2))] == [p.SEQ_MODULUS - 2, p.SEQ_MODULUS - 1, 0, 1]


def test_late_poll_still_stamps_samples_on_schedule() -> None:
    host = Host()
    host.read()
    host.send(p.Move(1, "A", 400))
    got = host.run(1.9, keepalive=False)  # one poll for 38 samples and the DONE
    s = samples(got)
    assert [x.t_ms for x in s] == [50 * (i + 1) for i in range(38)]
    done_at = got.index(p.Done(1))
    before, after = got[done_at - 1], got[done_at + 1]
    assert isinstance(before, p.Sample) and isinstance(after, p.Sample)
    assert (before.t_ms, before.ma, before.moving) == (950, 380, True)
    assert (after.t_ms, after.ma, after.moving) == (1000, 400, False)
    assert [x.ma for x in s[:3]] == [20, 40, 60]


@settings(max_examples=30, deadline=None)
@given(st.binary(max_size=200))
def test_noise_never_crashes_and_output_always_decodes(noise: bytes) -> None:
    host = Host()
    host.send_raw(noise)
    host.run(0.3)
    host.send_raw(b"\n")  # end whatever partial line the noise left
    assert host.send(p.Ping(78)) == [p.Ack(78, True)]


def test_the_watchdog_is_armed_by_the_first_host_line_as_on_the_board() -> None:
    # The rig firmware arms its watchdog at the first host line; a board nobody has greeted yet
    # (a daemon slow to open and speak, say) does not trip, so it cannot latch a daemon's e-stop.
    host = Host()
    host.read()
    assert p.Event("WATCHDOG", "silent") not in host.run(5.0, keepalive=False)
    assert host.send(p.Ping(1)) == [p.Ack(1, True)]
    assert p.Event("WATCHDOG", "silent") in host.run(2.5, keepalive=False)
