"""The twin firmware's reboot takes a cause, as the rig firmware's does (firmware/cdm_rig/rig.cpp):
an external reset keeps the actuator counts (``EVT RESET,EXT_KEPT``); a power-on reset starts
them, and the encoder counts, at 0 while the tendons and racks stay where they are."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from cdmsense import protocol as p
from cdmsense.clock import ManualClock, MonotonicClock
from cdmsense.rig.port import PortClosed
from cdmsense.sim.firmware import ReplugKind, ResetCause, TwinFirmware
from cdmsense.sim.inprocess import InProcessPortOpener, running_inprocess_twin
from cdmsense.sim.params import TwinParams
from cdmsense.sim.service import build_pty_twin
from cdmsense.sim.world import TwinWorld

P = TwinParams(slide=True, watchdog_s=1e6)


class Rig:
    def __init__(self) -> None:
        self.clock = ManualClock()
        self.world = TwinWorld(P, self.clock)
        self.fw = TwinFirmware(self.world, self.clock, P)
        self.decoder = p.LineDecoder(direction="device")
        self.read()
        self.arm(0)  # the first power-up lost nothing, and the host has heard it

    def arm(self, ident: int) -> None:
        assert self.send(p.Arm(ident)) == [p.Ack(ident, True)]

    def read(self) -> list[p.DeviceMessage]:
        out = []
        for item in self.decoder.feed(self.fw.poll()):
            assert not isinstance(item, p.LineError), item
            out.append(item)
        return out

    def send(self, message: p.HostMessage) -> list[p.DeviceMessage]:
        self.fw.receive(p.encode(message))
        return self.read()

    def run(self, seconds: float) -> list[p.DeviceMessage]:
        self.clock.advance(seconds)
        return self.read()

    def move(self, ident: int, actuator: p.Actuator, target: int) -> None:
        assert p.Ack(ident, True) in self.send(p.Move(ident, actuator, target))
        got: list[p.DeviceMessage] = []
        for _ in range(100):
            got += self.run(0.1)
            if p.Done(ident) in got:
                return
        raise AssertionError(f"no DONE {ident}: {got}")

    def reset(self, cause: ResetCause) -> tuple[list[p.DeviceMessage], p.Sample]:
        self.fw.reset(cause)
        boot = self.read()
        after = [m for m in self.run(0.06) if isinstance(m, p.Sample)]
        return boot, after[0]


def bent_rig() -> Rig:
    rig = Rig()
    rig.move(1, "A", 1000)
    rig.move(2, "B", 200)
    assert p.Ack(3, True) in rig.send(p.Slide(3, "B", 2000))
    rig.run(30.0)
    return rig


@pytest.mark.parametrize(("cause", "detail"), [("ext", "EXT_KEPT"), ("watchdog", "WDT_KEPT")])
def test_an_external_or_watchdog_reset_keeps_the_counts(cause: ResetCause, detail: str) -> None:
    rig = bent_rig()
    el, er = rig.world.encoder_counts()
    boot, sample = rig.reset(cause)
    assert boot == [rig.fw.hello(), p.Event("RESET", detail)]  # HELLO first, as rig.cpp
    assert (sample.seq, sample.ma, sample.mb) == (0, 1000, 200)
    assert (sample.el, sample.er) == (el, er)
    assert rig.world.actuator_steps() == (1000, 200)


@pytest.mark.parametrize(("cause", "detail"), [("power", "POR"), ("brownout", "BOR")])
def test_a_power_on_reset_restarts_the_counts_at_0_with_the_tendons_still_pulled(
        cause: ResetCause, detail: str) -> None:
    rig = bent_rig()
    boot, sample = rig.reset(cause)
    assert boot == [rig.fw.hello(), p.Event("RESET", detail)]
    assert (sample.ma, sample.mb, sample.el, sample.er) == (0, 0, 0, 0)
    assert not sample.homed_l and not sample.homed_r
    # The physical world stayed where it was: the tendons are pulled, the racks are in.
    assert rig.world.actuator_steps() == (1000, 200)
    assert rig.world.rfs_tip_depth_mm()[0] > 30.0
    # An external reset afterwards keeps the zeros the power-on reset started from.
    boot, sample = rig.reset("ext")
    assert boot[-1] == p.Event("RESET", "EXT_KEPT") and (sample.ma, sample.mb) == (0, 0)


@pytest.mark.parametrize("cause", ["power", "brownout"])
def test_after_a_restart_at_0_motion_waits_for_the_hosts_arm(cause: ResetCause) -> None:
    rig = bent_rig()
    rig.reset(cause)
    # A MOVE, SLIDE or HOME the host wrote before it read the restart: refused, nothing moves.
    for ident, command in enumerate([p.Move(4, "A", 1000), p.Slide(5, "B", 2000),
                                     p.Home(6, "L")], start=4):
        assert rig.send(command) == [p.Ack(ident, False, p.UNARMED_REASON)]
    rig.run(1.0)
    assert rig.world.actuator_steps() == (1000, 200)
    assert rig.fw.counters.refused_unarmed == 3
    assert rig.send(p.Zero(7)) == [p.Ack(7, True)]  # moves nothing: not held
    rig.arm(8)
    rig.move(9, "A", 100)  # the host heard the restart and decided: from the new zero
    assert rig.world.actuator_steps()[0] == 1100


def test_a_reset_that_kept_the_counts_holds_nothing_and_a_hello_request_arms() -> None:
    rig = bent_rig()
    rig.reset("ext")
    rig.move(4, "A", 900)  # EXT_KEPT: no ARM needed
    rig.reset("power")
    hello = rig.send(p.HelloRequest())  # a host starting its session reads this boot's HELLO
    assert hello == [rig.fw.hello()] and "arm" in hello[0].caps
    rig.move(5, "A", 100)
    assert rig.world.actuator_steps()[0] == 1000


def test_after_a_power_on_reset_a_move_to_the_old_target_pulls_further() -> None:
    rig = Rig()
    rig.move(1, "A", 700)
    rig.reset("power")
    rig.arm(10)  # a host that did not stop it (the daemon latches its e-stop instead)
    rig.move(2, "A", 700)  # the trial's next target, from the wrong zero
    assert rig.world.actuator_steps()[0] == 1400
    assert rig.fw.actuator_counts()[0] == 700
    rig.move(3, "A", 0)  # back to the firmware's 0: the tendon is still pulled by 700
    assert rig.world.actuator_steps()[0] == 700 and rig.fw.actuator_counts() == (0, 0)


def test_a_move_beyond_the_worlds_limit_stalls_there_and_the_count_goes_on() -> None:
    rig = Rig()
    rig.move(1, "A", 1000)
    rig.reset("power")
    rig.arm(10)
    rig.move(2, "A", 1000)  # 2000 steps of pull asked for; the tendon stops at max_steps
    assert rig.world.actuator_steps()[0] == P.max_steps
    assert rig.fw.actuator_counts()[0] == 1000  # the motor skipped the steps it counted
    rig.move(3, "A", 900)
    assert rig.world.actuator_steps()[0] == P.max_steps - 100


def test_a_damaged_kept_copy_makes_an_external_reset_start_at_0() -> None:
    rig = bent_rig()
    rig.fw.damage_kept_copy()
    boot, sample = rig.reset("ext")
    assert boot[-1] == p.Event("RESET", "EXT")
    assert (sample.ma, sample.mb) == (0, 0)
    assert rig.world.actuator_steps() == (1000, 200)
    boot, sample = rig.reset("ext")  # the copy written afresh at that boot is good again
    assert boot[-1] == p.Event("RESET", "EXT_KEPT")


def test_an_unknown_cause_is_refused() -> None:
    with pytest.raises(ValueError, match="reset cause"):
        Rig().fw.reset("magic")  # type: ignore[arg-type]


# --- a replugged cable, on the in-process transport (which resets on open, as DTR does) ---------


async def _banner_and_first_sample(opener: InProcessPortOpener) -> tuple[list[str], p.Sample]:
    port = await opener.open()
    decoder = p.LineDecoder(direction="device")
    resets: list[str] = []
    async with asyncio.timeout(5.0):
        while True:
            for item in decoder.feed(await port.read()):
                if isinstance(item, p.Event) and item.kind == "RESET":
                    resets.append(item.detail)
                if isinstance(item, p.Sample):
                    await port.close()
                    return resets, item


@pytest.mark.parametrize(("kind", "counts"), [("power", (0, 0)), ("dtr", (300, 0))])
async def test_a_replugged_usb_powered_board_reports_ext_kept_with_the_zeros_of_its_power_on(
        kind: ReplugKind, counts: tuple[int, int]) -> None:
    """The power-on banner goes out before the host has the port open (nobody hears it); the
    host's open then resets the board externally, which keeps what the power-on left: 0."""
    clock = MonotonicClock(scale=20.0)
    async with running_inprocess_twin(P, clock, closed_error=PortClosed, replug=kind) as twin:
        port = await twin.opener.open()
        await port.write(p.encode(p.Move(1, "A", 300)))
        async with asyncio.timeout(5.0):
            while twin.world.actuator_steps()[0] != 300 or twin.world.moving:
                await asyncio.sleep(0.005)
        twin.opener.unplug()
        twin.opener.replug()
        resets, sample = await _banner_and_first_sample(twin.opener)
        assert resets == ["EXT_KEPT"]  # all the host hears, either way
        assert (sample.ma, sample.mb) == counts
        assert twin.world.actuator_steps() == (300, 0)  # the tendon is pulled all the same


def test_an_unknown_replug_kind_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="replug"):
        build_pty_twin(tmp_path / "rig.tty", P, ManualClock(), replug="usb")  # type: ignore[arg-type]
