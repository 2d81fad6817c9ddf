"""The rig firmware (on simavr) and the twin firmware report each reset cause alike: the same
``EVT RESET`` detail after the same ``HELLO``, the same actuator counts, the same refusal of a
MOVE sent after a restart at 0 before the host's ARM (``ERR,unarmed``, nothing moves), and the
same pull of the tendon by a MOVE sent after the ARM (from the wrong zero).

The harness sets the cause's MCUSR flag after the reset (``reset ext|watchdog|power|brownout``),
and a power-on or brown-out also loses the SRAM, where the firmware keeps its counts. The racks
are in (their encoders far from 0): both keep the encoder counts through an external or watchdog
reset, as they keep the actuator counts, and start them at 0 after a power-on or brown-out.
"""

from __future__ import annotations

import pytest

from cdmsense import protocol as proto
from cdmsense.clock import ManualClock
from cdmsense.sim.firmware import ResetCause, TwinFirmware
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld
from support.firmware_sil import HostLink, SilRig, StandIn

pytestmark = pytest.mark.serial  # the firmware in real time on simavr, as the other SIL tests

CAUSES: tuple[ResetCause, ...] = ("ext", "watchdog", "power", "brownout")
START_STEPS = 60


def sil_move(host: HostLink, ident: int, target: int) -> None:
    assert host.request(proto.Move(ident, "A", target)).ok
    host.wait_for(lambda m: isinstance(m, proto.Done) and m.id == ident, 10.0, f"DONE {ident}")


RACKS_IN = {"L": 1500, "R": 2300}  # counts: the sensors slid in by hand


Reset = tuple[str, int, int, int, int, int, str]


def sil_resets(rig: SilRig, host: HostLink) -> list[Reset]:
    """(detail, ma, mb, el, er, the tendon's steps, the refusal of a MOVE sent at once) after
    each cause, arming and moving A back to its old count after each restart at 0."""
    out = []
    sil_move(host, 1, START_STEPS)
    host.keepalive_wait(0.5)  # the racks' encoder edges come at a bounded rate
    for n, cause in enumerate(CAUSES):
        mark = len(host.messages)
        rig.command(f"reset {cause}")
        host.wait_for(lambda m: isinstance(m, proto.Hello), 5.0, "HELLO", since=mark)
        evt = host.wait_for(lambda m: isinstance(m, proto.Event) and m.kind == "RESET", 5.0,
                            "EVT RESET", since=mark)
        assert isinstance(evt, proto.Event)
        at = max(i for i, m in enumerate(host.messages) if m is evt)
        hello_at = max(i for i, m in enumerate(host.messages[:at])
                       if isinstance(m, proto.Hello))
        assert hello_at >= mark  # HELLO, then EVT RESET
        s = host.wait_for(lambda m: isinstance(m, proto.Sample), 5.0, "a sample", since=at + 1)
        assert isinstance(s, proto.Sample)
        steps = rig.steps()["A"]
        at_once = host.request(proto.Move(20 + n, "A", START_STEPS))
        host.keepalive_wait(0.3)
        assert rig.steps()["A"] == steps or at_once.ok  # a refused MOVE moved nothing
        out.append((evt.detail, s.ma, s.mb, s.el, s.er, steps, at_once.reason or ""))
        if not at_once.ok:
            assert host.request(proto.Arm(30 + n)).ok
        if s.ma != START_STEPS:
            sil_move(host, 10 + n, START_STEPS)
    return out


def twin_resets() -> list[Reset]:
    params = TwinParams(slide=False, watchdog_s=1e6)
    clock = ManualClock()
    world = TwinWorld(params, clock)
    fw = TwinFirmware(world, clock, params)
    decoder = proto.LineDecoder(direction="device")

    def run(seconds: float) -> list[proto.DeviceMessage]:
        clock.advance(seconds)
        return [m for m in decoder.feed(fw.poll()) if not isinstance(m, proto.LineError)]

    def request(message: proto.Move | proto.Arm) -> proto.Ack:
        fw.receive(proto.encode(message))
        return next(m for m in run(0.0) if isinstance(m, proto.Ack) and m.id == message.id)

    def move(ident: int, target: int) -> None:
        fw.receive(proto.encode(proto.Move(ident, "A", target)))
        got = run(0.0)
        for _ in range(100):
            if proto.Done(ident) in got:
                return
            got += run(0.1)
        raise AssertionError(f"no DONE {ident}")

    out = []
    for rack, counts in RACKS_IN.items():
        world.move_rack_by_hand(rack, counts)
    run(0.1)
    fw.receive(proto.encode(proto.HelloRequest()))  # as HostLink.hello() does
    run(0.0)
    move(1, START_STEPS)
    for n, cause in enumerate(CAUSES):
        fw.reset(cause)
        boot = run(0.0)
        assert boot[0] == fw.hello() and isinstance(boot[1], proto.Event), boot
        s = next(m for m in run(0.06) if isinstance(m, proto.Sample))
        steps = world.actuator_steps()[0]
        at_once = request(proto.Move(20 + n, "A", START_STEPS))
        run(0.3)
        assert world.actuator_steps()[0] == steps or at_once.ok
        out.append((boot[1].detail, s.ma, s.mb, s.el, s.er, steps, at_once.reason or ""))
        if not at_once.ok:
            assert request(proto.Arm(30 + n)).ok
        if s.ma != START_STEPS:
            move(10 + n, START_STEPS)
    return out


def test_the_rig_firmware_and_the_twin_report_every_reset_cause_alike(
        firmware_built: None) -> None:
    stand_in = StandIn()
    stand_in.rack.update(RACKS_IN)
    with SilRig("stepdir", stand_in) as rig, rig.host() as host:
        host.hello()
        rig_side = sil_resets(rig, host)
    twin_side = twin_resets()
    # After a restart at 0 the MOVE sent at once is refused; after the ARM, POR's MOVE to 60
    # pulled the tendon to 120 (the daemon latches its e-stop instead of sending it).
    expected = [("EXT_KEPT", 60, 0, 60, ""), ("WDT_KEPT", 60, 0, 60, ""),
                ("POR", 0, 0, 60, "unarmed"), ("BOR", 0, 0, 120, "unarmed")]
    assert [(d, ma, mb, steps, why) for d, ma, mb, _, _, steps, why in rig_side] == expected
    assert [(d, ma, mb, steps, why) for d, ma, mb, _, _, steps, why in twin_side] == expected
    # The encoders: kept through EXT and WDT, 0 after a power-on or brown-out, on both.
    for side in (rig_side, twin_side):
        kept = [(el, er) for d, _, _, el, er, _, _ in side if d.endswith("_KEPT")]
        assert len(kept) == 2 and kept[0] == kept[1] and all(abs(c) > 1000 for c in kept[0])
        assert [(el, er) for d, _, _, el, er, _, _ in side if d in ("POR", "BOR")] == [(0, 0)] * 2
