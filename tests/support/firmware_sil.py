"""Software-in-the-loop coupling of the real rig firmware (on simavr) to a physics model.

:class:`SilRig` runs ``firmware/sil/build/cdm_sil`` on a built firmware ``.elf`` as a subprocess
and couples it, through the harness's line-based control channel, to a physics model: the step
pulses the firmware makes move the model's actuators (and racks), and the model's RFS readings and
encoder counts go back into the ADC and onto the encoder pins. The host side talks to the
harness's pseudo-terminal exactly as to a real board (:class:`HostLink`, pyserial at 115200).

The physics is cdmsense.sim's :class:`~cdmsense.sim.world.TwinWorld` (:class:`TwinPhysics`), on
a :class:`~cdmsense.clock.ManualClock` that follows the simulated CPU's time; :class:`StandIn`
is a few lines of physics for when the twin is not wanted. Everything here is synchronous: a
reader thread owns the harness's stdout, the test's thread owns the serial port.
"""

from __future__ import annotations

import fcntl
import math
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import serial

from cdmsense import protocol as proto
from support import ci

REPO = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = REPO / "firmware"
HARNESS = FIRMWARE_DIR / "sil" / "build" / "cdm_sil"
ARDUINO_CORE = Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino")
F_CPU_HZ = 16_000_000
HOME_PINS = ("L7", "L6")  # the racks' home switches, L and R (firmware/sil/sil_pins.h)
ADC_FULL_SCALE_MV = 5000  # AVCC; simavr converts mV * 1023 / 5000, truncating
ADC_MAX = 1023


def elf_path(variant: str) -> Path:
    return FIRMWARE_DIR / "build" / variant / "cdm_rig.elf"


def toolchain_missing() -> str | None:
    """Why the firmware cannot be built here, or None when everything is installed."""
    for tool in ("avr-gcc", "avr-g++", "avr-size", "avr-nm", "cc", "make", "pkg-config"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (run scripts/install-firmware-deps.sh)"
    if not ARDUINO_CORE.is_dir():
        return f"Debian's Arduino AVR core is missing at {ARDUINO_CORE} (arduino-core-avr)"
    probe = subprocess.run(["pkg-config", "--exists", "simavr"], check=False)
    if probe.returncode != 0:
        return "libsimavr-dev is not installed (run scripts/install-firmware-deps.sh)"
    return None


_build_lock = threading.Lock()


def build(*variants: str) -> None:
    """``make`` the harness and the firmware variants (incremental: quick when up to date).

    The build directories are shared: a file lock keeps two pytest processes (xdist workers)
    from running ``make`` in them at once, the thread lock two threads of one process."""
    lock_file = FIRMWARE_DIR / "build" / ".pytest-build.lock"
    lock_file.parent.mkdir(parents=True, exist_ok=True)
    with _build_lock, lock_file.open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        targets = [["-C", str(FIRMWARE_DIR / "sil")]]
        targets += [["-C", str(FIRMWARE_DIR), f"VARIANT={v}"] for v in variants]
        for args in targets:
            run = subprocess.run(
                ["make", "--no-print-directory", "-s", *args],
                capture_output=True,
                text=True,
                check=False,
            )
            if run.returncode != 0:
                raise RuntimeError(f"make {' '.join(args)} failed:\n{run.stdout}\n{run.stderr}")


# --- physics ------------------------------------------------------------------------------------


class Physics(Protocol):
    """What the harness needs from a model of the rig."""

    def advance_to(self, t_s: float) -> None: ...

    def step(self, channel: str, direction: int) -> None:
        """One step pulse of actuator ``A``/``B`` or rack ``L``/``R``, ``direction`` +1 or -1."""
        ...

    def adc_counts(self) -> tuple[float, float]:
        """What the two RFS dividers would read now, ADC counts 0..1023."""
        ...

    def encoder_counts(self) -> tuple[int, int]:
        """The two encoders' absolute counts now."""
        ...


class TwinPhysics:
    """cdmsense.sim's TwinWorld driven by the firmware's step pulses, on simulated time.

    The twin's actuators are commanded to the firmware's step count after every pulse and made
    fast enough to be there at once, so the stepper follows the pulses as a real one does. A rack
    step slides the rack by ``counts_per_rack_step`` encoder counts.
    """

    def __init__(
        self, *, seed: int = 0, slide: bool = False, counts_per_rack_step: int = 1, **params: object
    ) -> None:
        from cdmsense.clock import ManualClock
        from cdmsense.sim.params import TwinParams
        from cdmsense.sim.world import TwinWorld

        self.clock = ManualClock()
        self.params = TwinParams(seed=seed, slide=slide, actuator_speed_steps_s=1e6, **params)  # type: ignore[arg-type]
        self.world = TwinWorld(self.params, self.clock)
        self.steps = {"A": 0, "B": 0}
        self._counts_per_rack_step = counts_per_rack_step

    def advance_to(self, t_s: float) -> None:
        if t_s > self.clock.now():
            self.clock.advance(t_s - self.clock.now())
        self.world.advance()

    def step(self, channel: str, direction: int) -> None:
        if channel in ("A", "B"):
            pos = min(max(self.steps[channel] + direction, 0), self.params.max_steps)
            self.steps[channel] = pos
            self.world.move_actuator(channel, pos)  # type: ignore[arg-type]
        else:
            el, er = self.world.encoder_counts()
            now = el if channel == "L" else er
            self.world.move_rack_by_hand(
                channel,  # type: ignore[arg-type]
                now + direction * self._counts_per_rack_step,
            )

    def adc_counts(self) -> tuple[float, float]:
        return self.world.rfs_adc()

    def encoder_counts(self) -> tuple[int, int]:
        return self.world.encoder_counts()

    def home_switches(self) -> tuple[bool, bool]:
        """``(L, R)``: the rack's home switch is closed (the twin's: at the retracted end)."""
        return (self.world.home_switch_closed("L"), self.world.home_switch_closed("R"))


class StandIn:
    """A few lines of physics: each RFS reads its side's share of the bend, each rack's encoder
    shortens with the bend towards its side, racks move one count per step."""

    def __init__(self) -> None:
        self.steps = {"A": 0, "B": 0}
        self.rack = {"L": 0, "R": 0}

    def advance_to(self, t_s: float) -> None:
        pass

    def _bend(self) -> float:
        return (self.steps["A"] - self.steps["B"]) / 1440.0

    def step(self, channel: str, direction: int) -> None:
        if channel in self.steps:
            self.steps[channel] = min(max(self.steps[channel] + direction, 0), 1440)
        else:
            self.rack[channel] += direction

    def adc_counts(self) -> tuple[float, float]:
        bend = self._bend()
        return (500.0 + 300.0 * max(bend, 0.0), 500.0 + 300.0 * max(-bend, 0.0))

    def encoder_counts(self) -> tuple[int, int]:
        bend = self._bend()
        return (self.rack["L"] - round(200 * bend), self.rack["R"] + round(200 * bend))


# --- the harness --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TapLine:
    """A line the firmware sent, as the harness saw it leave the UART."""

    cycle: int
    line: str

    @property
    def t_s(self) -> float:
        return self.cycle / F_CPU_HZ


@dataclass
class _State:
    cycle: int = 0
    steps: dict[str, int] = field(default_factory=lambda: {"A": 0, "B": 0, "L": 0, "R": 0})
    pulses: list[tuple[int, str, int]] = field(default_factory=list)
    tap: list[TapLine] = field(default_factory=list)
    replies: list[str] = field(default_factory=list)
    exited: str | None = None
    error: BaseException | None = None


class SilRig:
    """One running firmware on simavr, coupled to a physics model; use it as a context manager."""

    def __init__(
        self,
        variant: str = "stepdir",
        physics: Physics | None = None,
        *,
        speed: float = 1.0,
        link: Path | None = None,
        reset_on_open: bool = True,
        harness_args: tuple[str, ...] = (),
    ) -> None:
        self.variant = variant
        self.elf = elf_path(variant)
        self.physics: Physics = (
            physics if physics is not None else TwinPhysics(slide=variant.endswith("slide"))
        )
        self._speed = speed
        self._link = link
        self._reset_on_open = reset_on_open
        self._harness_args = harness_args
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        # Guards _state and writes to the harness; re-entrant so wait() predicates may use the
        # public accessors.
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._state = _State()
        self._sent_mv: list[int | None] = [None, None]
        self._sent_enc: list[int | None] = [None, None]
        self._sent_home: list[int | None] = [None, None]
        self.pty_path = ""
        self._stopping = False

    # --- life cycle ---

    def start(self) -> SilRig:
        cmd = [str(HARNESS), "--speed", str(self._speed), "--lockstep"]
        if self._link is not None:
            cmd += ["--link", str(self._link)]
        if self._reset_on_open:
            cmd.append("--reset-on-open")  # as DTR resets a real Mega when its port is opened
        cmd += self._harness_args
        self._proc = subprocess.Popen(
            [*cmd, str(self.elf)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            bufsize=1,
        )
        assert self._proc.stdout is not None
        first = self._proc.stdout.readline().split()
        if len(first) != 2 or first[0] != "PTY":
            self.stop()
            raise RuntimeError(f"cdm_sil did not report its pty: {first!r}")
        self.pty_path = first[1]
        self._sync_inputs()  # the model's state before the firmware's first instruction counts
        self._reader = threading.Thread(
            target=self._read, name=f"cdm_sil {self.variant}", daemon=True
        )
        self._reader.start()
        return self

    def stop(self) -> None:
        proc = self._proc
        if proc is None:
            return
        self._stopping = True
        with suppress(OSError, ValueError):
            self.command("quit")
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=5)
        self._proc = None
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                with suppress(OSError):
                    pipe.close()
        if self._state.error is not None:
            raise RuntimeError("the SIL coupling thread failed") from self._state.error

    def __enter__(self) -> SilRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- control channel ---

    def command(self, line: str) -> None:
        proc = self._proc
        if proc is None or proc.stdin is None:
            raise OSError("the harness is not running")
        with self._lock:
            proc.stdin.write(line + "\n")
            proc.stdin.flush()

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        try:
            for raw in self._proc.stdout:
                self._handle(raw.rstrip("\n"))
        except BaseException as exc:  # surfaced by stop(); a thread must not die silently
            with self._cond:
                self._state.error = exc
        finally:
            with self._cond:
                if self._state.exited is None:
                    self._state.exited = "eof"
                self._cond.notify_all()

    def _handle(self, text: str) -> None:
        kind, _, rest = text.partition(" ")
        if kind == "U":
            cyc, _, line = rest.partition(" ")
            with self._cond:
                self._state.tap.append(TapLine(int(cyc), line))
            return
        if kind == "T":
            self._at(int(rest))
            self._sync_inputs()
        elif kind == "P":
            cyc, ch, sign = rest.split()
            d = 1 if sign == "+1" else -1
            self._at(int(cyc))
            self.physics.step(ch, d)
            with self._cond:
                self._state.steps[ch] += d
                self._state.pulses.append((int(cyc), ch, d))
            self._sync_inputs()
            if not self._stopping:
                self.command("sync")  # --lockstep: the firmware runs on once the pins are set
        elif kind in ("M", "E"):
            with self._cond:
                self._state.replies.append(text)
        elif kind == "X":
            with self._cond:
                self._state.exited = rest
        with self._cond:
            self._cond.notify_all()

    def _at(self, cycle: int) -> None:
        with self._cond:
            self._state.cycle = max(self._state.cycle, cycle)
        self.physics.advance_to(cycle / F_CPU_HZ)

    def _sync_inputs(self) -> None:
        """Push the model's RFS voltages and encoder counts to the pins, when they changed."""
        if self._stopping:
            return
        for ch, adc in enumerate(self.physics.adc_counts()):
            mv = adc_to_mv(adc)
            if mv != self._sent_mv[ch]:
                self._sent_mv[ch] = mv
                self.command(f"adc {ch} {mv}")
        for i, count in enumerate(self.physics.encoder_counts()):
            if count != self._sent_enc[i]:
                self._sent_enc[i] = count
                self.command(f"enc {'LR'[i]} {count}")
        home_switches = getattr(self.physics, "home_switches", None)
        if home_switches is not None:  # a normally open contact to GND: LOW when closed
            for i, closed in enumerate(home_switches()):
                level = 0 if closed else 1
                if level != self._sent_home[i]:
                    self._sent_home[i] = level
                    self.command(f"pin {HOME_PINS[i]} {level}")

    # --- observations ---

    @property
    def cycle(self) -> int:
        with self._lock:
            return self._state.cycle

    @property
    def sim_time_s(self) -> float:
        """The simulated time of the last event from the harness."""
        return self.cycle / F_CPU_HZ

    def steps(self) -> dict[str, int]:
        """Net step pulses per channel (A, B, L, R) since the start."""
        with self._lock:
            return dict(self._state.steps)

    def pulses(self) -> list[tuple[int, str, int]]:
        """Every step pulse: (cycle, channel, direction)."""
        with self._lock:
            return list(self._state.pulses)

    def tap(self) -> list[TapLine]:
        """Every line the firmware sent, with the cycle of its '$'."""
        with self._lock:
            return list(self._state.tap)

    def wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or self._state.exited is not None:
                    raise AssertionError(
                        f"timed out waiting for {what} (harness: {self._state.exited or 'running'})"
                    )
                self._cond.wait(min(left, 0.05))

    def wait_sim_time(self, t_s: float, timeout_s: float = 30.0) -> None:
        """Wait until the simulation has reached ``t_s`` seconds."""
        cycles = int(t_s * F_CPU_HZ)
        self.wait(lambda: self._state.cycle >= cycles, timeout_s, f"simulated t={t_s:.3f} s")

    def peek(self, symbol: str, size: int) -> bytes:
        """Bytes of a firmware variable, found by its symbol in the .elf."""
        addr = symbol_address(self.elf, symbol)
        with self._cond:
            start = len(self._state.replies)
        self.command(f"peek {addr:#x} {size}")
        found: list[str] = []

        def answered() -> bool:
            found[:] = [r for r in self._state.replies[start:] if r.startswith("M ")]
            return bool(found)

        self.wait(answered, 5.0, f"peek {symbol}")
        return bytes.fromhex(found[0].split()[2])

    def link_stats(self) -> dict[str, int]:
        raw = self.peek("g_link_stats", 8)
        names = ("lines_ok", "bad_crc", "malformed", "tx_dropped")
        return {n: int.from_bytes(raw[2 * i : 2 * i + 2], "little") for i, n in enumerate(names)}

    def set_estop_input(self, pressed: bool) -> None:
        """Open (pressed) or close the normally-closed e-stop contact on pin 38 (PD7)."""
        self.command(f"pin D7 {1 if pressed else 0}")

    @contextmanager
    def host(self) -> Iterator[HostLink]:
        """The host's side: the pty opened with pyserial as a real board's port."""
        link = HostLink(self.pty_path)
        try:
            yield link
        finally:
            link.close()


def adc_to_mv(adc: float) -> int:
    """The smallest whole millivolt at which simavr's ADC reads round(adc)."""
    counts = min(max(round(adc), 0), ADC_MAX)
    return min(math.ceil(counts * ADC_FULL_SCALE_MV / ADC_MAX), ADC_FULL_SCALE_MV)


_symbols: dict[tuple[Path, float], dict[str, int]] = {}


def symbol_address(elf: Path, symbol: str) -> int:
    key = (elf, elf.stat().st_mtime)
    if key not in _symbols:
        out = subprocess.run(
            ["avr-nm", "-C", str(elf)], capture_output=True, text=True, check=True
        ).stdout
        table: dict[str, int] = {}
        for line in out.splitlines():
            parts = line.split(maxsplit=2)
            if len(parts) == 3:
                table[parts[2]] = int(parts[0], 16)
        _symbols[key] = table
    return _symbols[key][symbol]


# --- the host side ------------------------------------------------------------------------------


class HostLink:
    """A host on the SIL rig's pty: writes protocol lines, decodes (and CRC-checks) the replies."""

    def __init__(self, path: str) -> None:
        self.port = serial.Serial(path, 115200, timeout=0.02)
        # Like a daemon's rig link, ping while waiting so the 2 s watchdog stays quiet; a test of
        # the watchdog turns this off.
        self.keepalive = True
        self._next_ping = 0.0
        self._ping_id = 1_000_000
        self._arm_id = 2_000_000  # the ids of the ARMs hello() sends
        self.decoder = proto.LineDecoder("device")
        self.messages: list[proto.DeviceMessage] = []
        self.errors: list[proto.LineError] = []

    def close(self) -> None:
        self.port.close()

    def send(self, message: proto.HostMessage) -> None:
        self.port.write(proto.encode(message))

    def send_raw(self, data: bytes) -> None:
        self.port.write(data)

    def pump(self) -> None:
        if self.keepalive and time.monotonic() >= self._next_ping:
            self._ping_id += 1
            self.send(proto.Ping(self._ping_id))
            self._next_ping = time.monotonic() + 0.5
        data = self.port.read(4096)
        for item in self.decoder.feed(data):
            if isinstance(item, proto.LineError):
                self.errors.append(item)
            else:
                self.messages.append(item)  # type: ignore[arg-type]

    def wait_for(
        self,
        predicate: Callable[[proto.DeviceMessage], bool],
        timeout_s: float = 5.0,
        what: str = "a message",
        since: int = 0,
    ) -> proto.DeviceMessage:
        """The first message from index ``since`` on that matches, reading until it comes."""
        deadline = time.monotonic() + timeout_s
        seen = since
        while True:
            while seen < len(self.messages):
                msg = self.messages[seen]
                seen += 1
                if predicate(msg):
                    return msg
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"no {what} within {timeout_s} s; last messages: {self.messages[-5:]!r}"
                )
            self.pump()

    def request(self, message: proto.HostMessage, timeout_s: float = 5.0) -> proto.Ack:
        """Send a command and return its ACK."""
        mark = len(self.messages)
        self.send(message)
        ident = getattr(message, "id", None)
        ack = self.wait_for(
            lambda m: isinstance(m, proto.Ack) and m.id == ident,
            timeout_s,
            f"ACK {ident}",
            since=mark,
        )
        assert isinstance(ack, proto.Ack)
        return ack

    def hello(self, timeout_s: float = 5.0) -> proto.Hello:
        """Ask who the rig is, then ARM it as the daemon does before its first motion: the
        request can reach a board still in its bootloader after the port opened (lost), and a
        boot that did not keep its counts holds motion until it is armed."""
        mark = len(self.messages)
        self.send(proto.HelloRequest())
        msg = self.wait_for(lambda m: isinstance(m, proto.Hello), timeout_s, "HELLO", since=mark)
        assert isinstance(msg, proto.Hello)
        if "arm" in msg.caps:
            self._arm_id += 1
            assert self.request(proto.Arm(self._arm_id), timeout_s).ok
        return msg

    def samples(self, since: int = 0) -> list[proto.Sample]:
        return [m for m in self.messages[since:] if isinstance(m, proto.Sample)]

    def latest_sample(self) -> proto.Sample:
        return self.wait_for(
            lambda m: isinstance(m, proto.Sample), 5.0, "a sample", since=len(self.messages)
        )  # type: ignore[return-value]

    def keepalive_wait(self, seconds: float) -> None:
        """Keep reading for ``seconds`` of wall time (pinging, unless keepalive is off)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()


def in_ci() -> bool:  # kept for the firmware tests' imports
    return ci.in_ci()
