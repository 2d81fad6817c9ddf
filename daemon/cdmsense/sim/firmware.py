"""An emulation of the rig firmware speaking serial protocol v1 (DESIGN §3), without any I/O.

The host's bytes go in through :meth:`TwinFirmware.receive`; :meth:`TwinFirmware.poll` runs the
firmware up to ``clock.now()`` and returns the bytes it sends; :meth:`TwinFirmware.next_deadline`
says when it next has something to say (a sample, a DONE, a watchdog trip), so a driver can sleep
until then. Events are processed in time order: samples are stamped and read at their own
scheduled times even if the caller polls late, so a ``ManualClock`` gives exact, repeatable data.

Behaviour worth knowing (all of it tested):

- ``HELLO`` at boot and in answer to HELLO; caps ``slide`` when the racks are motorised, and
  ``arm`` (as the rig firmware's) unless ``params.arm`` is off (firmware from before it).
- ``ARM id``: after a boot that did not keep its counts (POR, BOR, or a damaged kept copy: the
  detail without ``_KEPT``, the first power-up included), MOVE, SLIDE and HOME are refused with
  ``ACK id,ERR,unarmed`` until the host sends ``ARM`` or asks for ``HELLO``: a MOVE the host
  wrote before it read the restart would otherwise pull the tendon from the new zero. ARM is
  always ACKed OK; a boot that kept its counts needs none.
- ``S`` samples at the configured rate; ``seq`` +1 per sample mod 2^32 from 0 at boot;
  ``t_ms`` milliseconds since boot mod 2^32; flags bit0 moving, bit1 e-stopped, bit2 watchdog.
- ``MOVE id,A|B,target``: target outside 0..max_steps -> ``ACK id,ERR,range``; otherwise ACK OK
  and ``DONE id`` when that actuator reaches the target. A MOVE replaced by another MOVE on the
  same actuator, or stopped by STOP or by the watchdog, never sends DONE for the old id; a MOVE to
  where the actuator already is is ACKed and DONE at once. A MOVE clears the e-stop flag.
- ``STOP id``: always ACK OK (even when still), stops actuators and racks at once, sets flag
  bit1 until the next MOVE, sends ``EVT ESTOP,host``.
- ``ZERO id`` zeroes both encoders; ``RATE id,hz`` (1..500, else ERR) reschedules the next sample
  one new interval from now; ``PING id`` is answered with ACK OK.
- ``SLIDE id,L|R|B,target`` only with the slide capability (else ``ERR,noslide``); target outside
  the wire bound ±20000 counts (as the rig firmware's) -> ``ERR,range``, whatever the encoders'
  zero; DONE when every rack of it is there. A rack that stops at a channel end short of its
  target sends ``EVT LIMIT,L`` (or R) and no DONE.
- ``HOME id,L|R|B`` only with the home capability (else ``ERR,nohome``): the rack(s) drive back
  until the home switch closes (the retracted end stop), that encoder is zeroed there and its
  homed flag (bit3 L, bit4 R) set; DONE when every rack of it is homed; a rack whose switch does
  not close sends ``EVT HOME,L`` (or R) and no DONE. ZERO and a reboot clear the homed flags.
- Lines that fail framing or CRC are counted and otherwise ignored. A line with a good CRC and a
  parseable id but an unknown command or bad fields gets ``ACK id,ERR,<reason>``.
- Watchdog: armed by the first valid host line after boot, as in the rig firmware
  (``watchdog_armed``); then no valid host line for ``watchdog_s`` of device time stops all
  motion, sets flag bit2 and sends ``EVT WATCHDOG,silent``; the next valid host line clears it
  (and arms it again). A board nobody has spoken to since boot does not trip.
- :meth:`reset` is a reboot with a cause, as the rig firmware's (``firmware/cdm_rig/rig.cpp``):
  seq and t_ms restart at 0, the rate returns to default, flags and pending commands are
  cleared, motion stops, then ``HELLO`` and ``EVT RESET,<cause>[_KEPT]`` are sent (the first
  power-up sends them too, as ``POR``). The physical world (tendon pull, rack positions) stays
  where it is; what the firmware counts depends on the cause:

  ============ ========= ==========================================================================
  cause        detail    actuator counts (ma, mb); encoder counts (el, er)
  ============ ========= ==========================================================================
  ``ext``      EXT_KEPT  kept (the reset button, or DTR when the host opens the port); encoders kept
  ``watchdog`` WDT_KEPT  kept; encoders kept
  ``power``    POR       restart at 0 (a cable pulled on a USB-powered board); encoders restart at 0
  ``brownout`` BOR       restart at 0; encoders restart at 0
  ============ ========= ==========================================================================

  A kept copy that was damaged (:meth:`damage_kept_copy`, as a bootloader using that RAM would)
  makes an ``ext`` or ``watchdog`` reset start at 0 too, the encoders included, and say ``EXT``
  (or ``WDT``) without ``_KEPT``. After a restart at 0 the counts are offset from the world:
  MOVE and SLIDE targets are in the firmware's counts, so a MOVE to the old target pulls the
  tendon further, up to the world's limit (``max_steps``), where the stalled motor skips the
  steps the count still makes.
  The rig firmware keeps its encoder counts in the same copy (rig.cpp's ``Kept``), so both carry
  them on through an ``ext``/``watchdog`` reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from cdmsense import protocol as p
from cdmsense.clock import Clock
from cdmsense.sim.params import TwinParams
from cdmsense.sim.rfs import SensorSide
from cdmsense.sim.world import ActuatorName, TwinWorld

# Why the board restarted: the reset button or DTR (``ext``), the MCU's watchdog, power-on (the
# cable of a USB-powered board pulled and plugged back), a brown-out.
ResetCause = Literal["ext", "watchdog", "power", "brownout"]
RESET_CAUSES: tuple[ResetCause, ...] = ("ext", "watchdog", "power", "brownout")
# The MCUSR flag each cause sets, by the name the rig firmware sends (rig.cpp's rig_setup).
RESET_FLAG_NAMES: dict[ResetCause, str] = {"ext": "EXT", "watchdog": "WDT", "power": "POR",
                                           "brownout": "BOR"}
COLD_CAUSES: frozenset[ResetCause] = frozenset({"power", "brownout"})  # RAM lost: nothing kept
KEPT_SUFFIX = "_KEPT"
# What a pulled and replugged cable does to the board: ``power``, a USB-powered board (the
# paper's rig: an Arduino fed by its USB cable) restarts from power-on; ``dtr``, a board with its
# own supply keeps running, and only the host opening the port again resets it (DTR: ``ext``).
ReplugKind = Literal["power", "dtr"]
REPLUG_KINDS: tuple[ReplugKind, ...] = ("power", "dtr")
REPLUG_CAUSES: dict[ReplugKind, ResetCause] = {"power": "power", "dtr": "ext"}
MAX_CATCHUP_SAMPLES = 1000  # a poll that is later than this many intervals skips the rest
TIME_EPS_S = 1e-9  # events due within this of "now" are due now (float sums of intervals)


@dataclass(slots=True)
class FirmwareCounters:
    """What the firmware counted since boot (kept across :meth:`TwinFirmware.reset`)."""

    bad_crc_lines: int = 0
    malformed_lines: int = 0
    commands: int = 0
    samples_sent: int = 0
    samples_skipped: int = 0
    resets: int = 0
    refused_unarmed: int = 0  # MOVE, SLIDE and HOME refused since a restart, before ARM


class TwinFirmware:
    """The firmware state machine around one :class:`TwinWorld`."""

    def __init__(self, world: TwinWorld, clock: Clock, params: TwinParams) -> None:
        self.world = world
        self.params = params
        self._clock = clock
        self._decoder = p.LineDecoder(direction="host")
        self.counters = FirmwareCounters()
        self._out = bytearray()
        # The world's actuator steps at which the firmware counts 0 (both 0 until a restart at
        # 0 leaves the tendons pulled), and whether the copy of the counts kept through a
        # reset is intact (the rig firmware writes it at every step, and at a cold boot).
        self._origin: dict[ActuatorName, int] = {"A": 0, "B": 0}
        self._goal: dict[ActuatorName, int] = {}
        self._kept_valid = True
        self.last_reset_detail = ""
        self._boot(cause="power", first=True)

    # --- public -------------------------------------------------------------------------------

    def reset(self, cause: ResetCause = "ext") -> None:
        """Reboot for ``cause`` (the reset button by default); the physical world stays where
        it is, and the firmware's counts are kept or restart at 0 as the rig firmware's do."""
        if cause not in RESET_CAUSES:
            raise ValueError(f"reset cause {cause!r} is not one of {', '.join(RESET_CAUSES)}")
        self.counters.resets += 1
        self._out.clear()
        self._boot(cause=cause)

    def damage_kept_copy(self) -> None:
        """Spoil the kept copy of the counts (its check word no longer matches): the next
        reset, whatever its cause, starts the counts at 0."""
        self._kept_valid = False

    def actuator_counts(self) -> tuple[int, int]:
        """``(ma, mb)`` as the firmware counts them (the world's steps less the origin)."""
        a, b = self.world.actuator_steps()
        return (a - self._origin["A"], b - self._origin["B"])

    def receive(self, data: bytes) -> None:
        """Bytes from the host. Complete lines are acted on at ``clock.now()``."""
        self._run_until(self._clock.now())
        for item in self._decoder.feed(data):
            self._handle(item)

    def poll(self) -> bytes:
        """Run up to ``clock.now()``; the bytes to send to the host (possibly empty)."""
        self._run_until(self._clock.now())
        out = bytes(self._out)
        self._out.clear()
        return out

    def next_deadline(self) -> float:
        """Clock time at which :meth:`poll` will next have output (samples, DONE, watchdog)."""
        due = [self._next_sample_s]
        if (self._pending_moves or self._pending_slide is not None
                or self._pending_home is not None):
            due.append(self.world.motion_end_s())
        if self._watchdog_armed and not self._watchdog_tripped:
            due.append(self._last_host_s + self.params.watchdog_s)
        return min(due)

    @property
    def rate_hz(self) -> int:
        return self._rate_hz

    @property
    def flags(self) -> int:
        """The status flags a sample sent now would carry."""
        flags = 0
        if self.world.moving:
            flags |= p.FLAG_MOVING
        if self._estopped:
            flags |= p.FLAG_ESTOP
        if self._watchdog_tripped:
            flags |= p.FLAG_WATCHDOG
        if "L" in self._homed:
            flags |= p.FLAG_HOMED_L
        if "R" in self._homed:
            flags |= p.FLAG_HOMED_R
        return flags

    def hello(self) -> p.Hello:
        """The identification this firmware sends."""
        return p.Hello(self.params.firmware_name, self.params.firmware_version,
                       p.PROTOCOL_VERSION, self.params.caps)

    # --- boot and time ------------------------------------------------------------------------

    def _boot(self, *, cause: ResetCause, first: bool = False) -> None:
        now = self._clock.now()
        self.world.advance_to(now)
        self.world.stop()
        kept = cause not in COLD_CAUSES and self._kept_valid
        if not kept:
            # The counts start at 0 where the tendons and racks are now (rig.cpp's
            # restore_positions writes a fresh kept copy of 0, 0).
            a, b = self.world.actuator_steps()
            self._origin = {"A": a, "B": b}
            self._kept_valid = True
            if not first:  # at the first power-up they read 0 anyway
                self.world.zero_encoders()
        self._goal = {}
        self._boot_s = now
        self._seq = 0
        self._rate_hz = self.params.sample_rate_hz
        self._schedule_from(now)
        self._last_host_s = now
        self._watchdog_tripped = False
        self._watchdog_armed = False  # until the host first speaks, as the firmware does
        self._estopped = False
        # A boot that lost the counts holds motion until the host has heard of it (ARM).
        self._armed = kept or not self.params.arm
        self._pending_moves: dict[ActuatorName, int] = {}
        self._pending_slide: tuple[int, tuple[str, ...]] | None = None
        self._pending_home: tuple[int, tuple[SensorSide, ...]] | None = None
        self._homed: set[str] = set()  # racks whose encoder counts from their home switch
        self._decoder = p.LineDecoder(direction="host")
        self._send(self.hello())
        self.last_reset_detail = RESET_FLAG_NAMES[cause] + (KEPT_SUFFIX if kept else "")
        self._send(p.Event("RESET", self.last_reset_detail))

    def _schedule_from(self, origin_s: float) -> None:
        """Samples due at ``origin + n / rate`` for n = 1, 2, ... (no drift from float sums)."""
        self._sched_origin_s = origin_s
        self._sched_n = 1
        self._next_sample_s = origin_s + 1.0 / self._rate_hz

    def _run_until(self, t_s: float) -> None:
        """Process every event due up to ``t_s`` in time order."""
        behind = (t_s - self._next_sample_s) * self._rate_hz
        if behind > MAX_CATCHUP_SAMPLES:
            skip = math.floor(behind) - 1
            self._sched_n += skip
            self._next_sample_s = self._sched_origin_s + self._sched_n / self._rate_hz
            self._seq = (self._seq + skip) % p.SEQ_MODULUS
            self.counters.samples_skipped += skip
        while True:
            due = self.next_deadline()
            if due > t_s + TIME_EPS_S:
                break
            self.world.advance_to(due)
            self._check_motion()
            if (self._watchdog_armed and not self._watchdog_tripped
                    and due + TIME_EPS_S >= self._last_host_s + self.params.watchdog_s):
                self._trip_watchdog()
            if due + TIME_EPS_S >= self._next_sample_s:
                self._emit_sample()
        self.world.advance_to(t_s)
        self._check_motion()

    def _emit_sample(self) -> None:
        w = self.world
        rl, rr = w.rfs_adc()
        el, er = w.encoder_counts()
        ma, mb = self.actuator_counts()
        t_ms = math.floor((self._next_sample_s - self._boot_s) * 1000.0 + 1e-6)
        self._send(p.Sample(self._seq, t_ms % p.SEQ_MODULUS, round(rl, 3), round(rr, 3),
                            el, er, ma, mb, self.flags))
        self._seq = (self._seq + 1) % p.SEQ_MODULUS
        self._sched_n += 1
        self._next_sample_s = self._sched_origin_s + self._sched_n / self._rate_hz
        self.counters.samples_sent += 1

    def _check_motion(self) -> None:
        for act, ident in list(self._pending_moves.items()):
            if not self.world.actuator_moving(act):
                del self._pending_moves[act]
                self._stall_at_limit(act)
                self._send(p.Done(ident))
        if self._pending_slide is not None:
            ident, sides = self._pending_slide
            if not any(self.world.rack_moving(s) for s in ("L", "R") if s in sides):
                self._pending_slide = None
                limited = [s for s in ("L", "R") if s in sides and self.world.rack_limit_hit(s)]
                for s in limited:
                    self._send(p.Event("LIMIT", s))
                if not limited:
                    self._send(p.Done(ident))
        if self._pending_home is not None:
            ident, racks = self._pending_home
            if not any(self.world.rack_moving(s) for s in racks):
                self._pending_home = None
                missed = [s for s in racks if not self.world.home_switch_closed(s)]
                for s in racks:
                    if s not in missed:
                        self.world.zero_encoder(s)
                        self._homed.add(s)
                for s in missed:
                    self._send(p.Event("HOME", s))
                if not missed:
                    self._send(p.Done(ident))

    def _stall_at_limit(self, act: ActuatorName) -> None:
        """A MOVE that ran the tendon into the world's limit short of its target (the counts
        offset by a restart at 0): the motor stalled there and skipped the rest of the steps,
        which the firmware counted all the same."""
        goal = self._goal.pop(act, None)
        if goal is not None:
            self._origin[act] = self.world.actuator_steps()[0 if act == "A" else 1] - goal

    def _trip_watchdog(self) -> None:
        self._watchdog_tripped = True
        self._halt()
        self._send(p.Event("WATCHDOG", "silent"))

    def _halt(self) -> None:
        self.world.stop()
        self._goal.clear()  # stopped short: the count stays with the motor
        self._pending_moves.clear()
        self._pending_slide = None
        self._pending_home = None

    # --- host lines ---------------------------------------------------------------------------

    def _handle(self, item: p.DeviceMessage | p.HostMessage | p.LineError) -> None:
        if isinstance(item, p.LineError):
            self._handle_bad_line(item)
            return
        self._host_alive()
        self.counters.commands += 1
        match item:
            case p.HelloRequest():
                self._armed = True  # a host starting its session: it hears this boot's HELLO
                self._send(self.hello())
            case p.Arm(ident) if self.params.arm:
                self._armed = True
                self._send(p.Ack(ident, True))
            case p.Move(ident) | p.Slide(ident) | p.Home(ident) if not self._armed:
                self.counters.refused_unarmed += 1
                self._send(p.Ack(ident, False, p.UNARMED_REASON))
            case p.Move(ident, actuator, target):
                self._move(ident, actuator, target)
            case p.Stop(ident):
                self._halt()
                self._estopped = True
                self._send(p.Ack(ident, True))
                self._send(p.Event("ESTOP", "host"))
            case p.Zero(ident):
                self.world.zero_encoders()
                self._homed.clear()  # the counts no longer start at the home switches
                self._send(p.Ack(ident, True))
            case p.Rate(ident, hz):
                if not p.MIN_RATE_HZ <= hz <= p.MAX_RATE_HZ:
                    self._send(p.Ack(ident, False, "range"))
                else:
                    self._rate_hz = hz
                    self._schedule_from(self.world.t_s)
                    self._send(p.Ack(ident, True))
            case p.Slide(ident, side, target):
                self._slide(ident, side, target)
            case p.Home(ident, side):
                self._home(ident, side)
            case p.Ping(ident):
                self._send(p.Ack(ident, True))
            case p.Arm(ident):  # firmware from before ARM: an unknown command
                self._send(p.Ack(ident, False, "unknown"))
            case _:  # a device message sent by the host: not a command
                self.counters.malformed_lines += 1

    def _move(self, ident: int, actuator: ActuatorName, target: int) -> None:
        if not p.MIN_TARGET_STEPS <= target <= min(p.MAX_TARGET_STEPS, self.params.max_steps):
            self._send(p.Ack(ident, False, "range"))
            return
        self._estopped = False
        world_target = min(target + self._origin[actuator], self.params.max_steps)
        self.world.move_actuator(actuator, world_target)
        if world_target != target + self._origin[actuator]:
            self._goal[actuator] = target
        else:
            self._goal.pop(actuator, None)
        self._pending_moves[actuator] = ident  # replaces (and silences) an older id
        self._send(p.Ack(ident, True))
        self._check_motion()

    def _slide(self, ident: int, side: p.Side, target: int) -> None:
        if not self.params.slide:
            self._send(p.Ack(ident, False, "noslide"))
            return
        if not p.MIN_RACK_COUNT <= target <= p.MAX_RACK_COUNT:
            self._send(p.Ack(ident, False, "range"))
            return
        sides: tuple[str, ...] = ("L", "R") if side == "B" else (side,)
        self._pending_home = None  # a SLIDE supersedes a homing in progress
        self.world.slide_rack(side, target)
        self._pending_slide = (ident, sides)
        self._send(p.Ack(ident, True))
        self._check_motion()

    def _home(self, ident: int, side: p.Side) -> None:
        if "home" not in self.params.caps:
            self._send(p.Ack(ident, False, "nohome"))
            return
        racks: tuple[SensorSide, ...] = ("L", "R") if side == "B" else (side,)
        self._pending_slide = None  # and a homing a SLIDE
        for s in racks:
            self._homed.discard(s)
        self.world.home_rack(side)
        self._pending_home = (ident, racks)
        self._send(p.Ack(ident, True))
        self._check_motion()

    def _handle_bad_line(self, err: p.LineError) -> None:
        if err.kind == "crc":
            self.counters.bad_crc_lines += 1
            return
        self.counters.malformed_lines += 1
        try:
            body = p.split_line(err.line)
        except p.ProtocolError:
            return  # framing fault: nothing trustworthy to answer
        self._host_alive()  # a good CRC: the host is there, even if it speaks nonsense
        fields = body.split(",")
        if len(fields) >= 2 and fields[1].isdigit() and int(fields[1]) <= 2**31 - 1:
            known = fields[0] in ("HELLO", "MOVE", "STOP", "ZERO", "RATE", "SLIDE", "HOME",
                                  "PING", "ARM")
            self._send(p.Ack(int(fields[1]), False, "badargs" if known else "unknown"))

    def _host_alive(self) -> None:
        self._last_host_s = self.world.t_s
        self._watchdog_tripped = False
        self._watchdog_armed = True

    def _send(self, message: p.DeviceMessage) -> None:
        self._out += p.encode(message)
