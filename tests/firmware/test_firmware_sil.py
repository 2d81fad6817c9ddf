"""The rig firmware, built for the Mega 2560 and run on simavr, against protocol v1 and the twin."""

from __future__ import annotations

import itertools
import time

import pytest

from cdmsense import protocol as proto
from support.firmware_sil import F_CPU_HZ, HostLink, SilRig, StandIn, TwinPhysics

pytestmark = pytest.mark.serial


def is_ack(ident: int) -> object:
    return lambda m: isinstance(m, proto.Ack) and m.id == ident


def is_done(ident: int) -> object:
    return lambda m: isinstance(m, proto.Done) and m.id == ident


def test_hello_protocol_1(sil_rig: SilRig) -> None:
    with sil_rig.host() as host:
        hello = host.hello()
        assert hello == proto.Hello("cdm_rig", "1.0.0", 1, ("arm",))
        host.latest_sample()
        # Everything the firmware said decodes with the host's decoder and its CRCs hold.
        assert not [e for e in host.errors if e.kind == "crc"]
    # The boot banner, straight from the UART tap: HELLO then EVT RESET (opening the port reset
    # the board, as DTR does, so this may be the second boot, with the positions kept).
    boot = [proto.LineDecoder().feed(t.line.encode() + b"\n")[0] for t in sil_rig.tap()[:4]]
    banners = list(itertools.pairwise(boot))
    # Whether the positions survive depends on whether the first boot had run far enough to mark
    # its RAM before the port opened (a loaded machine opens it sooner): both are correct boots.
    assert any(a == proto.Hello("cdm_rig", "1.0.0", 1, ("arm",))
               and b in (proto.Event("RESET", "NONE_KEPT"), proto.Event("RESET", "NONE"))
               for a, b in banners), banners


def test_cold_boot_banner(firmware_built: None) -> None:
    with SilRig("stepdir", StandIn(), reset_on_open=False) as rig:
        rig.wait(lambda: len(rig.tap()) >= 2, 5.0, "the boot banner")
        assert [t.line for t in rig.tap()[:2]] == [
            proto.frame("HELLO,cdm_rig,1.0.0,1,arm").decode().strip(),
            proto.frame("EVT,RESET,POR").decode().strip(),
        ]
        assert rig.tap()[1].t_s < 0.01  # at once, before the first sample


def test_slide_capability_and_hello_again(sil_rig_slide: SilRig) -> None:
    with sil_rig_slide.host() as host:
        assert host.hello().caps == ("slide", "home", "arm")


def test_every_line_carries_a_valid_crc(sil_rig: SilRig, host: HostLink) -> None:
    host.keepalive_wait(0.8)
    tapped = sil_rig.tap()
    assert len(tapped) > 5
    decoder = proto.LineDecoder("device")
    for t in tapped:
        (item,) = decoder.feed(t.line.encode() + b"\r\n")
        assert not isinstance(item, proto.LineError), (t.line, item)
    # And the one CRC check value of DESIGN.md section 3.
    assert proto.frame("123456789").endswith(b"*29B1\n")


def test_move_bounds_and_malformed_commands_get_ack_err(sil_rig: SilRig, host: HostLink) -> None:
    assert host.request(proto.Move(1, "A", 1441)) == proto.Ack(1, False, "range")
    assert host.request(proto.Move(2, "B", -1)) == proto.Ack(2, False, "range")
    host.send_raw(proto.frame("MOVE,3,C,100"))
    assert host.wait_for(is_ack(3)) == proto.Ack(3, False, "args")
    host.send_raw(proto.frame("MOVE,4,A,12x"))
    assert host.wait_for(is_ack(4)) == proto.Ack(4, False, "args")
    host.send_raw(proto.frame("MOVE,5,A"))
    assert host.wait_for(is_ack(5)) == proto.Ack(5, False, "args")
    host.send_raw(proto.frame("FLY,6,high"))
    assert host.wait_for(is_ack(6)) == proto.Ack(6, False, "unknown")
    assert host.request(proto.Rate(7, 0)) == proto.Ack(7, False, "range")
    assert host.request(proto.Rate(8, 501)) == proto.Ack(8, False, "range")
    assert host.request(proto.Slide(9, "L", 100)) == proto.Ack(9, False, "unsupported")
    before = sil_rig.link_stats()
    # Bad CRC, lower-case CRC, no CRC, no id: ignored and counted, never answered.
    host.send_raw(b"$MOVE,10,A,100*0000\n")
    good = proto.frame("MOVE,11,A,100").decode()
    host.send_raw(good[:-5].encode() + good[-5:-1].lower().encode() + b"\n")
    host.send_raw(b"$MOVE,12,A,100\r\n")
    host.send_raw(proto.frame("MOVE"))
    host.send_raw(b"garbage without a dollar\n")
    assert host.request(proto.Ping(13)) == proto.Ack(13, True)
    host.send_raw(proto.frame("PING,14")[:-1] + b"\r\n")  # CR LF is accepted
    assert host.wait_for(is_ack(14)) == proto.Ack(14, True)
    after = sil_rig.link_stats()
    assert after["bad_crc"] - before["bad_crc"] == 1
    assert after["malformed"] - before["malformed"] == 4
    answered = {m.id for m in host.messages if isinstance(m, proto.Ack)}
    assert answered.isdisjoint({10, 11, 12})
    assert sil_rig.steps()["A"] == 0  # none of them moved anything


def test_move_makes_step_pulses_then_done(sil_rig: SilRig, host: HostLink) -> None:
    assert host.request(proto.Move(21, "A", 120)) == proto.Ack(21, True)
    host.wait_for(is_done(21), 5.0, "DONE 21")
    assert sil_rig.steps()["A"] == 120
    assert host.latest_sample().ma == 120
    pulses = [p for p in sil_rig.pulses() if p[1] == "A"]
    assert all(d == +1 for _, _, d in pulses)
    # Non-blocking constant-rate stepping: 400 steps/s in simulated time.
    span_s = (pulses[-1][0] - pulses[0][0]) / F_CPU_HZ
    assert span_s == pytest.approx(119 / 400, rel=0.02)
    # Back down, and a move to where it already is is done at once.
    assert host.request(proto.Move(22, "A", 100)).ok
    host.wait_for(is_done(22))
    assert sil_rig.steps()["A"] == 100
    mark = len(host.messages)
    assert host.request(proto.Move(23, "A", 100)).ok
    host.wait_for(is_done(23), since=mark)
    assert host.request(proto.Move(24, "B", 30)).ok
    host.wait_for(is_done(24))
    sample = host.latest_sample()
    assert (sample.ma, sample.mb, sample.moving) == (100, 30, False)
    assert sil_rig.physics.steps == {"A": 100, "B": 30}  # type: ignore[attr-defined]


@pytest.mark.slow
def test_encoder_counts_match_the_twin_exactly(sil_rig: SilRig, host: HostLink) -> None:
    world = sil_rig.physics.world  # type: ignore[attr-defined]
    world.move_rack_by_hand("L", 1500)  # the operator slides the sensors in by hand
    world.move_rack_by_hand("R", 2300)
    assert host.request(proto.Move(31, "A", 400)).ok
    host.wait_for(is_done(31), 5.0)
    host.keepalive_wait(0.3)  # the encoder edges are generated at a bounded rate
    sample = host.latest_sample()
    el, er = world.encoder_counts()
    assert (sample.el, sample.er) == (el, er)
    assert el != 1500 and er != 2300  # bending changed the channel lengths
    assert host.request(proto.Zero(32)).ok
    assert (host.latest_sample().el, host.latest_sample().er) == (0, 0)
    assert host.request(proto.Move(33, "A", 0)).ok
    host.wait_for(is_done(33), 5.0)
    host.keepalive_wait(0.3)
    el2, er2 = world.encoder_counts()
    sample = host.latest_sample()
    assert (sample.el, sample.er) == (el2 - el, er2 - er)
    assert sil_rig.peek("g_encoder_errors", 2) == b"\x00\x00"


@pytest.mark.slow
def test_rfs_readings_follow_the_twin(sil_rig: SilRig, host: HostLink) -> None:
    world = sil_rig.physics.world  # type: ignore[attr-defined]
    world.move_rack_by_hand("B", world.params.section_depth_counts(5))  # sensors at the tip
    host.keepalive_wait(0.3)
    straight = host.latest_sample()
    assert host.request(proto.Move(41, "A", 1000)).ok
    host.wait_for(is_done(41), 6.0)
    host.keepalive_wait(0.4)
    bent = host.latest_sample()
    rl, rr = world.rfs_adc()
    assert bent.rl == pytest.approx(rl, abs=8)
    assert bent.rr == pytest.approx(rr, abs=8)
    assert abs(bent.rl - straight.rl) > 20 or abs(bent.rr - straight.rr) > 20
    assert any(not s.rl.is_integer() for s in host.samples())  # oversampled averages


def test_stand_in_physics_also_couples(firmware_built: None) -> None:
    with SilRig("stepdir", StandIn()) as rig, rig.host() as host:
        host.hello()
        assert host.request(proto.Move(51, "A", 144)).ok
        host.wait_for(is_done(51))
        host.keepalive_wait(0.2)
        sample = host.latest_sample()
        assert (sample.el, sample.er) == (-20, 20)
        assert sample.rl == pytest.approx(530, abs=1)


@pytest.mark.slow
def test_watchdog_trips_when_the_host_goes_silent(sil_rig: SilRig, host: HostLink) -> None:
    host.keepalive = False
    assert host.request(proto.Move(61, "A", 1440)).ok
    last_line_s = sil_rig.sim_time_s
    evt = host.wait_for(
        lambda m: isinstance(m, proto.Event) and m.kind != "RESET", 8.0, "EVT WATCHDOG"
    )
    assert evt == proto.Event("WATCHDOG", "host_silent")
    # The host may read the line off its pty before the UART tap has recorded it.
    sil_rig.wait(lambda: any("WATCHDOG" in t.line for t in sil_rig.tap()), 5.0,
                 "the WATCHDOG line in the UART tap")
    tripped_at = next(t for t in sil_rig.tap() if "WATCHDOG" in t.line).t_s
    assert tripped_at - last_line_s == pytest.approx(2.0, abs=0.1)
    stopped_at = sil_rig.steps()["A"]
    assert 0 < stopped_at < 1440
    host.wait_for(lambda m: isinstance(m, proto.Sample) and m.watchdog_tripped, 2.0)
    t0 = sil_rig.sim_time_s
    sil_rig.wait_sim_time(t0 + 0.5)
    assert sil_rig.steps()["A"] == stopped_at  # motion stopped, and stays stopped
    sample = host.latest_sample()
    assert sample.watchdog_tripped and not sample.moving and sample.ma == stopped_at
    assert not any(isinstance(m, proto.Done) for m in host.messages)
    host.keepalive = True
    # The host is back: motion resumes only when it is commanded again, which clears the flag.
    assert host.request(proto.Move(62, "A", stopped_at + 10)).ok
    host.wait_for(is_done(62))
    assert not host.latest_sample().watchdog_tripped


@pytest.mark.slow
def test_pings_keep_the_watchdog_quiet(sil_rig: SilRig, host: HostLink) -> None:
    t0 = sil_rig.sim_time_s
    while sil_rig.sim_time_s < t0 + 2.6:
        host.keepalive_wait(0.2)
    assert not any(isinstance(m, proto.Event) and m.kind == "WATCHDOG" for m in host.messages)


def test_estop_during_a_move(sil_rig: SilRig, host: HostLink) -> None:
    assert host.request(proto.Move(71, "A", 1440)).ok
    host.wait_for(lambda m: isinstance(m, proto.Sample) and m.ma > 50, 5.0)
    assert host.request(proto.Stop(72)) == proto.Ack(72, True)
    host.wait_for(lambda m: m == proto.Event("ESTOP", "host"))
    at_stop = sil_rig.steps()["A"]
    sil_rig.wait_sim_time(sil_rig.sim_time_s + 0.3)
    assert sil_rig.steps()["A"] == at_stop
    sample = host.latest_sample()
    assert sample.estopped and not sample.moving and sample.ma == at_stop < 1440
    assert not any(isinstance(m, proto.Done) for m in host.messages)
    # Always acknowledged, even when already stopped.
    assert host.request(proto.Stop(73)) == proto.Ack(73, True)
    assert host.request(proto.Move(74, "A", 0)).ok  # a new MOVE clears the e-stop
    host.wait_for(is_done(74), 5.0)
    assert not host.latest_sample().estopped


def test_estop_input_stops_and_refuses_moves(sil_rig: SilRig, host: HostLink) -> None:
    assert host.request(proto.Move(81, "B", 1440)).ok
    host.wait_for(lambda m: isinstance(m, proto.Sample) and m.mb > 20, 5.0)
    sil_rig.set_estop_input(True)
    host.wait_for(lambda m: m == proto.Event("ESTOP", "input"))
    at_stop = sil_rig.steps()["B"]
    assert host.request(proto.Move(82, "B", 0)) == proto.Ack(82, False, "estop")
    sil_rig.set_estop_input(False)
    host.keepalive_wait(0.2)
    assert sil_rig.steps()["B"] == at_stop
    assert host.request(proto.Move(83, "B", 0)).ok
    host.wait_for(is_done(83), 5.0)


@pytest.mark.slow
@pytest.mark.parametrize("hz", [20, 100, 250])
def test_sample_rate_holds_within_2_percent(sil_rig: SilRig, host: HostLink, hz: int) -> None:
    assert host.request(proto.Rate(90, hz)).ok
    start_cycle = sil_rig.cycle
    duration_s = max(1.5, 40 / hz)
    deadline = time.monotonic() + 30
    while sil_rig.sim_time_s < start_cycle / F_CPU_HZ + duration_s + 0.1:
        host.keepalive_wait(0.1)
        assert time.monotonic() < deadline
    lines = [
        t
        for t in sil_rig.tap()
        if t.line.startswith("$S,") and t.cycle > start_cycle + F_CPU_HZ // hz
    ]  # from the first full period after the RATE on
    decoded = [proto.LineDecoder().feed(t.line.encode() + b"\n")[0] for t in lines]
    samples = [s for s in decoded if isinstance(s, proto.Sample)]
    assert len(samples) == len(lines) >= 20
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no sample dropped
    n = len(samples) - 1
    rate_by_t_ms = n / ((samples[-1].t_ms - samples[0].t_ms) / 1000)
    rate_by_cycles = n / ((lines[-1].cycle - lines[0].cycle) / F_CPU_HZ)
    print(f"RATE {hz}: {rate_by_t_ms:.3f} Hz by t_ms, {rate_by_cycles:.4f} Hz by cycles")
    assert rate_by_t_ms == pytest.approx(hz, rel=0.02)
    assert rate_by_cycles == pytest.approx(hz, rel=0.02)
    # And the host, reading the pty, saw the same lines with intact CRCs.
    assert not [e for e in host.errors if e.kind == "crc"]


def test_slide_moves_the_racks_to_the_encoder_target(sil_rig_slide: SilRig) -> None:
    with sil_rig_slide.host() as host:
        host.hello()
        assert host.request(proto.Slide(101, "B", 300)).ok
        host.wait_for(is_done(101), 5.0)
        host.keepalive_wait(0.1)
        sample = host.latest_sample()
        assert abs(sample.el - 300) <= 2 and abs(sample.er - 300) <= 2
        world = sil_rig_slide.physics.world  # type: ignore[attr-defined]
        assert (sample.el, sample.er) == world.encoder_counts()
        assert host.request(proto.Slide(102, "L", 100_000)) == proto.Ack(102, False, "range")


def test_home_after_a_zero_elsewhere_returns_the_reference(sil_rig_slide: SilRig) -> None:
    world = sil_rig_slide.physics.world  # type: ignore[attr-defined]
    with sil_rig_slide.host() as host:
        host.hello()
        assert host.request(proto.Slide(171, "B", 300)).ok
        host.wait_for(is_done(171), 15.0)
        assert host.request(proto.Zero(172)).ok  # the reference is now 300 counts in
        host.keepalive_wait(0.1)
        assert abs(host.latest_sample().el) <= 1 and not host.latest_sample().homed_l
        # Sliding back out is a negative count: accepted (the bound is the wire range).
        assert host.request(proto.Slide(173, "L", -100)).ok
        host.wait_for(is_done(173), 15.0)
        assert host.request(proto.Home(174, "B")).ok
        host.wait_for(is_done(174), 30.0)
        host.keepalive_wait(0.1)
        sample = host.latest_sample()
        assert (sample.el, sample.er) == (0, 0) and sample.homed_l and sample.homed_r
        assert world.rfs_tip_depth_mm() == pytest.approx((0.0, 0.0), abs=1e-9)
        assert not sample.moving
        # ZERO moves the reference off the switches: the homed flags go.
        assert host.request(proto.Zero(175)).ok
        host.keepalive_wait(0.1)
        assert not host.latest_sample().homed_l and not host.latest_sample().homed_r


class BrokenHomeSwitch(TwinPhysics):
    """The left home switch's wire is cut: it never reads closed."""

    def home_switches(self) -> tuple[bool, bool]:
        _, right = super().home_switches()
        return (False, right)


def test_a_home_switch_that_never_closes_ends_the_home_with_evt_home(
        firmware_built: None) -> None:
    with SilRig("stepdir-slide", BrokenHomeSwitch(slide=True)) as rig, rig.host() as host:
        host.hello()
        assert host.request(proto.Slide(181, "L", 200)).ok
        host.wait_for(is_done(181), 15.0)
        assert host.request(proto.Home(182, "L")).ok
        evt = host.wait_for(lambda m: isinstance(m, proto.Event) and m.kind == "HOME", 30.0)
        assert evt == proto.Event("HOME", "L")
        host.keepalive_wait(0.2)
        sample = host.latest_sample()
        assert not sample.moving and not sample.homed_l
        assert not any(isinstance(m, proto.Done) and m.id == 182 for m in host.messages)
    # The stepdir build without racks has no HOME at all.
    with SilRig("stepdir") as rig, rig.host() as host:
        host.hello()
        assert host.request(proto.Home(183, "B")) == proto.Ack(183, False, "nohome")


def test_motor_shield_driver_steps_through_the_pca9685(firmware_built: None) -> None:
    """The Adafruit Motor Shield v2 build: the same protocol, steps decoded from the I2C coils."""
    with SilRig("mshield") as rig, rig.host() as host:
        host.hello()
        assert host.request(proto.Move(111, "A", 60)).ok
        assert host.request(proto.Move(112, "B", 40)).ok
        host.wait_for(is_done(111), 5.0)
        host.wait_for(is_done(112), 5.0)
        assert host.request(proto.Move(113, "A", 25)).ok
        host.wait_for(is_done(113), 5.0)
        assert rig.steps() == {"A": 25, "B": 40, "L": 0, "R": 0}
        sample = host.latest_sample()
        assert (sample.ma, sample.mb) == (25, 40)
        pulses_a = [c for c, ch, d in rig.pulses() if ch == "A" and d > 0]
        span_s = (pulses_a[-1] - pulses_a[0]) / F_CPU_HZ
        assert span_s == pytest.approx(59 / 400, rel=0.05)  # I2C writes do not slow the steps
        assert not [m for m in host.messages if isinstance(m, proto.Event) and m.kind == "LIMIT"]


def test_joystick_jogs_only_after_it_was_centred(firmware_built: None) -> None:
    with SilRig("stepdir-joystick") as rig, rig.host() as host:
        host.hello()
        host.keepalive_wait(0.3)  # the stick reads 0 V at boot: full deflection, so no jog
        assert rig.steps() == {"A": 0, "B": 0, "L": 0, "R": 0}
        rig.command("adc 2 2500")
        rig.command("adc 3 2500")
        host.keepalive_wait(0.2)
        assert rig.steps()["A"] == 0
        rig.command("adc 3 5000")  # Y full up: pretension, both tendons pull
        host.wait_for(lambda m: isinstance(m, proto.Sample) and m.ma > 20 and m.mb > 20, 5.0)
        assert host.latest_sample().moving
        rig.command("adc 3 2500")
        host.keepalive_wait(0.2)
        held = rig.steps()
        host.keepalive_wait(0.2)
        assert rig.steps() == held  # centred: no jog
        assert held["A"] == held["B"]
        rig.command("adc 2 5000")  # X full: bend, A pulls and B pays out
        host.wait_for(lambda m: isinstance(m, proto.Event) and m.kind == "LIMIT", 5.0)
        rig.command("adc 2 2500")
        host.keepalive_wait(0.2)
        s = host.latest_sample()
        assert s.mb == 0 and s.ma > held["A"]
        assert next(
            m for m in host.messages if isinstance(m, proto.Event) and m.kind == "LIMIT"
        ) == proto.Event("LIMIT", "B_MIN")


@pytest.mark.slow
def test_500_hz_overflows_the_line_and_shows_as_seq_gaps(sil_rig: SilRig, host: HostLink) -> None:
    """115200 baud carries ~11.7 kB/s: at 500 Hz some sample lines do not fit. They are dropped
    whole (never a torn line), seq still counts them, and ACKs still get through."""
    assert host.request(proto.Rate(120, 500)).ok
    start = sil_rig.cycle
    sil_rig.wait_sim_time(start / F_CPU_HZ + 1.0)
    assert host.request(proto.Ping(121)).ok
    assert host.request(proto.Rate(122, 20)).ok
    lines = [t for t in sil_rig.tap() if t.line.startswith("$S,") and t.cycle > start]
    samples = [proto.LineDecoder().feed(t.line.encode() + b"\n")[0] for t in lines]
    assert all(isinstance(s, proto.Sample) for s in samples)
    seqs = [s.seq for s in samples]  # type: ignore[union-attr]
    generated = seqs[-1] - seqs[0] + 1
    assert len(seqs) < generated  # gaps
    sent_rate = len(seqs) / ((lines[-1].cycle - lines[0].cycle) / F_CPU_HZ)
    assert 150 < sent_rate < 400  # what fits: about 11 700 bytes/s over 35..45-byte lines
    # Every gap inside the window was counted (drops at its edges fall outside it).
    assert 0 <= sil_rig.link_stats()["tx_dropped"] - (generated - len(seqs)) <= 2
    assert not [e for e in host.errors if e.kind == "crc"]


def test_a_reset_keeps_the_actuator_positions(sil_rig: SilRig, host: HostLink) -> None:
    """Opening the port resets a Mega (DTR): the tendons stay where they are, and so does ma."""
    assert host.request(proto.Move(131, "A", 60)).ok
    host.wait_for(is_done(131), 5.0)
    mark = len(host.messages)
    sil_rig.command("reset")
    host.wait_for(lambda m: isinstance(m, proto.Hello), 5.0, "HELLO after reset", since=mark)
    evt = host.wait_for(lambda m: isinstance(m, proto.Event), 5.0, "EVT RESET", since=mark)
    assert evt == proto.Event("RESET", "NONE_KEPT")  # simavr's reset sets no MCUSR flag
    sample = host.latest_sample()
    assert (sample.seq < 5, sample.ma, sample.mb) == (True, 60, 0)
    assert host.request(proto.Move(132, "A", 0)).ok
    host.wait_for(is_done(132), 5.0)
    assert sil_rig.steps()["A"] == 0


class JammedRacks(StandIn):
    """The rack motors turn, but the racks do not move: the encoders never follow."""

    def step(self, channel: str, direction: int) -> None:
        if channel in ("A", "B"):
            super().step(channel, direction)


def test_a_rack_that_does_not_follow_ends_the_slide_with_limit(firmware_built: None) -> None:
    with SilRig("stepdir-slide", JammedRacks()) as rig, rig.host() as host:
        host.hello()
        assert host.request(proto.Slide(141, "R", 500)).ok
        evt = host.wait_for(lambda m: isinstance(m, proto.Event) and m.kind == "LIMIT", 5.0)
        assert evt == proto.Event("LIMIT", "R_STALL")
        assert rig.steps()["R"] == 50  # CDM_RACK_STALL_STEPS, then it gave up
        host.keepalive_wait(0.2)
        assert rig.steps()["R"] == 50
        assert not host.latest_sample().moving
        assert not any(isinstance(m, proto.Done) for m in host.messages)


def test_a_missing_motor_shield_stops_the_rig_and_refuses_moves(firmware_built: None) -> None:
    with SilRig("mshield", StandIn(), harness_args=("--no-shield",)) as rig, rig.host() as host:
        host.hello()
        evt = host.wait_for(lambda m: isinstance(m, proto.Event) and m.kind == "LIMIT", 5.0)
        assert evt == proto.Event("LIMIT", "DRIVER_A")
        assert host.request(proto.Move(151, "A", 10)) == proto.Ack(151, False, "driver")
        assert host.latest_sample().estopped
        assert host.request(proto.Ping(152)).ok  # the loop never hung on the I2C bus
        assert rig.steps() == {"A": 0, "B": 0, "L": 0, "R": 0}


def test_a_coarse_rack_stops_once_it_crosses_the_target(firmware_built: None) -> None:
    """10 counts per rack step and a 2-count tolerance: it must not hunt around the target."""
    with (
        SilRig("stepdir-slide", TwinPhysics(slide=True, counts_per_rack_step=10)) as rig,
        rig.host() as host,
    ):
        host.hello()
        assert host.request(proto.Slide(161, "L", 1234)).ok
        host.wait_for(is_done(161), 5.0)
        host.keepalive_wait(0.1)
        assert abs(host.latest_sample().el - 1234) <= 10
        assert rig.steps()["L"] == 124  # straight there, no hunting
