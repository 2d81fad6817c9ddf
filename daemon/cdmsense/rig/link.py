"""The rig link: owns the serial port, speaks protocol v1, reconnects, counts what goes wrong.

One :class:`RigLink` per rig. :meth:`RigLink.run` is its connection loop, run by the daemon's
supervisor: open the port, wait for HELLO (an Arduino resets when its port is opened), then read
lines, answer commands and send a PING heartbeat, until the port goes away; then back off and
try again. Commands can be sent from any task while the link is up.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from cdmsense import protocol as p
from cdmsense.bus import Broadcast, Subscription
from cdmsense.rig.errors import (
    CommandRejected,
    CommandTimeout,
    DoneTimeout,
    HandshakeFailed,
    InterruptCause,
    LinkDown,
    MotionInterrupted,
)
from cdmsense.rig.port import Port, PortClosed, PortOpener

log = logging.getLogger(__name__)

_ID_WRAP = 2**31 - 1
# An EVT RESET detail ending so says the actuator counts survived the reset (rig.cpp)
KEPT_SUFFIX = "_KEPT"
# The detail of the EVT RESET the link makes up when the firmware refuses a motion as unarmed and
# no HELLO or EVT RESET of that restart was heard (rig/reset_watch.py names it in words)
UNHEARD_RESET = "UNHEARD"


@dataclass(slots=True)
class LinkCounters:
    """What the link has seen since the daemon started (Prometheus counters are built on it)."""

    lines_good: int = 0
    samples: int = 0
    bad_crc: int = 0
    unparseable: int = 0
    seq_gaps: int = 0
    samples_missed: int = 0
    reconnects: int = 0
    connects: int = 0
    commands_sent: int = 0
    command_errors: int = 0
    command_timeouts: int = 0
    device_events: int = 0
    firmware_resets: int = 0
    # EVT RESET by what the firmware says of its actuator counts: kept (``…_KEPT``) or
    # restarted at 0 (any other detail: POR, BOR, WDT, EXT, NONE, an older twin's ``boot``)
    resets_counts_kept: int = 0
    resets_counts_restarted: int = 0


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """A change in the link's state, or an event the firmware sent (``EVT``)."""

    kind: Literal["connected", "lost", "device_event", "firmware_reset"]
    detail: str = ""
    t: float = field(default_factory=time.time)


@dataclass(frozen=True, slots=True)
class LinkTiming:
    """How patient the link is; defaults suit a real Arduino at 115200 baud."""

    hello_timeout_s: float = 4.0
    hello_retry_s: float = 0.5
    ack_timeout_s: float = 1.0
    ping_interval_s: float = 0.5
    stale_after_s: float = 3.0
    backoff_initial_s: float = 0.1
    backoff_max_s: float = 1.0


Interlock = Callable[[], str | None]
EventHook = Callable[[LinkEvent], None]
SampleHook = Callable[[p.Sample], None]


class RigLink:
    """Protocol v1 over a :class:`~cdmsense.rig.port.Port` made fresh by ``opener`` per attempt.

    ``interlock``, when given, is asked before every MOVE, SLIDE, HOME and ZERO: a reason (the
    daemon's e-stop latch) refuses the command with :class:`CommandRejected` and nothing is
    sent. STOP, RATE, PING and HELLO are never held back.
    """

    def __init__(self, opener: PortOpener, timing: LinkTiming | None = None, *,
                 interlock: Interlock | None = None) -> None:
        self.opener = opener
        self.timing = timing or LinkTiming()
        self.interlock = interlock
        self._hooks: list[tuple[EventHook | None, SampleHook | None]] = []
        self.counters = LinkCounters()
        self.hello: p.Hello | None = None
        self.latest_sample: p.Sample | None = None
        self.last_error: str = ""
        self._port: Port | None = None
        self._connected = asyncio.Event()
        self._next_id = 0
        self._acks: dict[int, asyncio.Future[p.Ack]] = {}
        self._dones: dict[int, asyncio.Future[None]] = {}
        self._motion_by_actuator: dict[str, int] = {}
        self._last_seq: int | None = None
        self._last_line_at = 0.0
        self._hello_seen = asyncio.Event()
        self._samples: Broadcast[p.Sample] = Broadcast()
        self._events: Broadcast[LinkEvent] = Broadcast()
        self.connected_since: float | None = None
        # Why the last port that opened did not connect (None once one did): logged once each
        self.handshake_problem: HandshakeFailed | None = None
        # STOPs written to the rig, and when (monotonic s): the e-stop watch tells the rig's
        # answer to the daemon's own STOP (EVT ESTOP,host and the flag rising) from a new one.
        self.stops_sent = 0
        self.stop_sent_at: float | None = None
        # The id and target of the latest MOVE written per actuator (the reset watch's bound on
        # where a tendon may be), and whether this session's first sample has been heard: after a
        # reconnect or a restart, motion waits for it, so that a rig that lost its counts is
        # caught (rig/reset_watch.py, in the sample's dispatch) before anything moves.
        self.move_targets: dict[str, tuple[int, int]] = {}
        self._counts_heard = asyncio.Event()
        self._heard_before = False
        # Firmware with the ``arm`` capability holds motion after a restart that lost its counts
        # until the host's ARM: sent before the first motion after any HELLO or EVT RESET, once
        # the interlock and the first sample have let that motion go (docs/protocol.md, "Resets").
        # HELLOs and EVT RESETs heard, and how many of them the last ARM's ACK answered.
        self._restarts_heard = 0
        self._armed_for = -1
        self._arm_lock = asyncio.Lock()

    # --- public state -----------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    @property
    def caps(self) -> frozenset[str]:
        return frozenset(self.hello.caps) if self.hello else frozenset()

    def subscribe_samples(self, maxsize: int = 1024) -> Subscription[p.Sample]:
        return self._samples.subscribe(maxsize)

    def subscribe_events(self, maxsize: int = 256) -> Subscription[LinkEvent]:
        return self._events.subscribe(maxsize)

    def add_listener(self, *, on_event: EventHook | None = None,
                     on_sample: SampleHook | None = None) -> Callable[[], None]:
        """Call the hooks synchronously, in the dispatch of each event or sample, before any
        subscriber hears of it (for the e-stop, which must not wait a loop turn); they must
        not block. Returns the function that removes them."""
        entry = (on_event, on_sample)
        self._hooks.append(entry)

        def remove() -> None:
            if entry in self._hooks:
                self._hooks.remove(entry)

        return remove

    def _emit(self, event: LinkEvent) -> None:
        for on_event, _ in tuple(self._hooks):
            if on_event is not None:
                try:
                    on_event(event)
                except Exception:
                    log.exception("rig %s: an event hook failed", self.opener.description)
        self._events.publish(event)

    async def wait_connected(self, timeout_s: float | None = None) -> p.Hello:
        """Wait until the link is up and the firmware has said HELLO (and, for a rig heard
        before, until its first sample since, for at most ``stale_after_s``: whoever waits
        to move it learns first whether it restarted without its counts)."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            raise LinkDown(
                f"rig at {self.opener.description} not connected after {timeout_s} s"
                + (f" ({self.last_error})" if self.last_error else "")
            ) from None
        await self.wait_counts_heard(self.timing.stale_after_s)
        assert self.hello is not None
        return self.hello

    def status(self) -> dict[str, object]:
        """A JSON-ready summary for ``/api/status``."""
        sample = self.latest_sample
        return {
            "port": self.opener.description,
            "connected": self.connected,
            "connected_since": self.connected_since,
            "hello": None
            if self.hello is None
            else {
                "name": self.hello.name,
                "fw_version": self.hello.fw_version,
                "protocol": self.hello.protocol,
                "caps": list(self.hello.caps),
            },
            "last_error": self.last_error,
            "handshake": None if self.handshake_problem is None else {
                "problem": self.handshake_problem.kind,
                "message": str(self.handshake_problem)},
            "counters": {k: getattr(self.counters, k) for k in LinkCounters.__slots__},
            "latest_sample": None
            if sample is None
            else {
                "seq": sample.seq,
                "t_ms": sample.t_ms,
                "rl": sample.rl,
                "rr": sample.rr,
                "el_counts": sample.el,
                "er_counts": sample.er,
                "ma_steps": sample.ma,
                "mb_steps": sample.mb,
                "flags": sample.flags,
                "moving": sample.moving,
                "estopped": sample.estopped,
                "watchdog_tripped": sample.watchdog_tripped,
                "homed_l": sample.homed_l,
                "homed_r": sample.homed_r,
            },
        }

    # --- commands -----------------------------------------------------------------------------

    async def move(
        self,
        actuator: Literal["A", "B"],
        target_steps: int,
        *,
        wait: bool = True,
        timeout_s: float = 30.0,
    ) -> None:
        """Move an actuator to an absolute target (0..1440 steps); with ``wait``, until DONE."""
        if actuator not in ("A", "B"):
            raise ValueError(f"actuator must be 'A' or 'B', not {actuator!r}")
        if not p.MIN_TARGET_STEPS <= target_steps <= p.MAX_TARGET_STEPS:
            raise ValueError(
                f"target {target_steps} steps is outside "
                f"{p.MIN_TARGET_STEPS}..{p.MAX_TARGET_STEPS} steps"
            )
        await self._checked_counts(f"MOVE {actuator} {target_steps}")
        ident = self._new_id()
        self.move_targets[actuator] = (ident, target_steps)  # before the write: it may move now
        await self._motion(p.Move(ident, actuator, target_steps), actuator, wait, timeout_s)

    async def slide(
        self,
        side: Literal["L", "R", "B"],
        target_counts: int,
        *,
        wait: bool = True,
        timeout_s: float = 30.0,
    ) -> None:
        """Move the RFS rack(s) to an absolute encoder count (needs the ``slide`` capability)."""
        if side not in ("L", "R", "B"):
            raise ValueError(f"side must be 'L', 'R' or 'B', not {side!r}")
        if "slide" not in self.caps:
            raise CommandRejected("SLIDE", "the firmware has no 'slide' capability")
        await self._checked_counts(f"SLIDE {side} {target_counts}")
        ident = self._new_id()
        await self._motion(p.Slide(ident, side, target_counts), f"rack{side}", wait, timeout_s)

    async def home(
        self,
        side: Literal["L", "R", "B"],
        *,
        wait: bool = True,
        timeout_s: float = 60.0,
    ) -> None:
        """Home the RFS rack(s): each drives back to its home switch, whose position becomes
        encoder count 0 (needs the ``home`` capability); with ``wait``, until DONE."""
        if side not in ("L", "R", "B"):
            raise ValueError(f"side must be 'L', 'R' or 'B', not {side!r}")
        if "home" not in self.caps:
            raise CommandRejected("HOME", "the firmware has no 'home' capability (no home "
                                          "switches on the racks)")
        await self._checked_counts(f"HOME {side}")
        ident = self._new_id()
        await self._motion(p.Home(ident, side), f"rack{side}", wait, timeout_s)

    async def stop(self) -> None:
        """E-stop both actuators. Sent at once, ahead of anything else; waits for its ACK."""
        ident = self._new_id()
        self.stops_sent += 1  # before the write: its answer can come before the ACK is awaited
        self.stop_sent_at = time.monotonic()
        await self._command(p.Stop(ident), "STOP")

    async def zero(self) -> None:
        """Zero both encoders."""
        self._check_interlock("ZERO")
        await self._command(p.Zero(self._new_id()), "ZERO")

    async def set_rate(self, hz: int) -> None:
        """Set the firmware's sample rate (1..500 Hz)."""
        if not p.MIN_RATE_HZ <= hz <= p.MAX_RATE_HZ:
            raise ValueError(f"rate {hz} Hz is outside {p.MIN_RATE_HZ}..{p.MAX_RATE_HZ} Hz")
        await self._command(p.Rate(self._new_id(), hz), f"RATE {hz}")

    async def ping(self) -> None:
        await self._command(p.Ping(self._new_id()), "PING")

    def _check_interlock(self, what: str) -> None:
        why = self.interlock() if self.interlock is not None else None
        if why:
            raise CommandRejected(what, why, interlocked=True)

    async def _checked_counts(self, what: str) -> None:
        """The interlock, asked again once the rig's counts are known: after a reconnect or a
        restart of a rig that has sent samples before, wait (up to ``stale_after_s``) for the
        first sample, whose dispatch lets the reset watch latch a rig that lost its counts."""
        self._check_interlock(what)
        if not self._heard_before or self._counts_heard.is_set():
            return
        try:
            async with asyncio.timeout(self.timing.stale_after_s):
                await self._counts_heard.wait()
        except TimeoutError:
            raise LinkDown(f"cannot send {what}: no sample from {self.opener.description} "
                           f"for {self.timing.stale_after_s:g} s since it (re)connected, so "
                           "its actuator counts are unknown") from None
        self._check_interlock(what)

    async def wait_counts_heard(self, timeout_s: float | None = None) -> bool:
        """Wait until the first sample since the last (re)connect or restart has been
        dispatched (at once for a rig never heard before); ``False`` on timeout."""
        if not self._heard_before:
            return True
        try:
            async with asyncio.timeout(timeout_s):
                await self._counts_heard.wait()
        except TimeoutError:
            return False
        return True

    # --- connection loop ----------------------------------------------------------------------

    async def run(self) -> None:
        """Connect, serve, and reconnect with back-off, forever (until cancelled)."""
        attempt = 0
        unavailable_logged = False
        handshakes_logged: set[str] = set()
        while True:
            try:
                port = await self.opener.open()
            except OSError as exc:
                self.last_error = f"cannot open {self.opener.description}: {exc}"
                if not unavailable_logged:
                    log.warning("rig %s unavailable: %s; retrying with back-off",
                                self.opener.description, exc)
                    unavailable_logged = True
            else:
                try:
                    await self._session(port)
                except HandshakeFailed as exc:
                    self.last_error = str(exc)
                    self.handshake_problem = exc
                    if exc.kind not in handshakes_logged:
                        handshakes_logged.add(exc.kind)
                        log.warning("rig %s; retrying with back-off", exc)
                except (OSError, TimeoutError, LinkDown) as exc:
                    self.last_error = str(exc) or type(exc).__name__
                finally:
                    was_connected = self.connected
                    await self._teardown(port)
                if was_connected:
                    attempt = 0
                    unavailable_logged = True  # the loss is logged here, once
                    handshakes_logged.clear()  # a problem after a good session is news again
                    self._emit(LinkEvent("lost", self.last_error))
                    log.warning("rig %s lost: %s", self.opener.description, self.last_error)
            delay = min(self.timing.backoff_max_s, self.timing.backoff_initial_s * 2**attempt)
            attempt = min(attempt + 1, 16)
            await asyncio.sleep(delay)

    async def _session(self, port: Port) -> None:
        """Serve one open port until it fails; raises what ended it."""
        self._port = port
        self._decoder = p.LineDecoder("device")
        self._hello_seen.clear()
        self._counts_heard.clear()
        self._last_seq = None
        self._last_line_at = time.monotonic()
        reader = asyncio.create_task(self._read_loop(port), name="rig-reader")
        tasks: set[asyncio.Task[None]] = {reader}
        try:
            handshake = asyncio.create_task(self._handshake(), name="rig-handshake")
            tasks.add(handshake)
            await _first_completed(tasks)
            tasks.discard(handshake)
            self.counters.connects += 1
            if self.counters.connects > 1:
                self.counters.reconnects += 1
            self.connected_since = time.time()
            self.handshake_problem = None
            self._connected.set()
            assert self.hello is not None
            log.info(
                "rig %s connected: %s firmware %s, protocol %d, caps %s",
                self.opener.description, self.hello.name, self.hello.fw_version,
                self.hello.protocol, "+".join(self.hello.caps) or "none",
            )
            self._emit(LinkEvent("connected", self.hello.name))
            tasks.add(asyncio.create_task(self._heartbeat(), name="rig-heartbeat"))
            await _first_completed(tasks)
            raise LinkDown(f"link to {self.opener.description} ended")
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    async def _handshake(self) -> None:
        deadline = time.monotonic() + self.timing.hello_timeout_s
        # Give a freshly reset board a moment to boot and greet us before asking.
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.timing.hello_retry_s):
                await self._hello_seen.wait()
        while not self._hello_seen.is_set():
            if time.monotonic() >= deadline:
                raise HandshakeFailed(
                    "no_hello", f"{self.opener.description}: port open, no HELLO in "
                    f"{self.timing.hello_timeout_s:g} s (is the rig's firmware on this port, "
                    "at this baud rate?)")
            await self._write(p.encode(p.HelloRequest()))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.timing.hello_retry_s):
                    await self._hello_seen.wait()
        assert self.hello is not None
        if self.hello.protocol != p.PROTOCOL_VERSION:
            raise HandshakeFailed(
                "protocol", f"{self.opener.description}: protocol version "
                f"{self.hello.protocol}, expected {p.PROTOCOL_VERSION} ({self.hello.name} "
                f"firmware {self.hello.fw_version}: update the firmware or the daemon)")

    async def _read_loop(self, port: Port) -> None:
        while True:
            data = await port.read()
            for item in self._decoder.feed(data):
                self._dispatch(item)

    async def _heartbeat(self) -> None:
        while True:
            await asyncio.sleep(self.timing.ping_interval_s)
            if time.monotonic() - self._last_line_at > self.timing.stale_after_s:
                raise LinkDown(
                    f"{self.opener.description} silent for {self.timing.stale_after_s} s"
                )
            await self._write(p.encode(p.Ping(self._new_id())))

    async def _teardown(self, port: Port) -> None:
        self._connected.clear()
        self._port = None
        self.connected_since = None
        with contextlib.suppress(OSError):
            await port.close()
        lost = LinkDown(f"link to {self.opener.description} lost: {self.last_error}")
        pending: list[asyncio.Future[p.Ack] | asyncio.Future[None]] = [
            *self._acks.values(), *self._dones.values()]
        for fut in pending:
            if not fut.done():
                fut.set_exception(lost)
        self._acks.clear()
        self._dones.clear()
        self._motion_by_actuator.clear()

    # --- incoming -----------------------------------------------------------------------------

    def _dispatch(self, item: p.DeviceMessage | p.HostMessage | p.LineError) -> None:
        if isinstance(item, p.LineError):
            if item.kind == "crc":
                self.counters.bad_crc += 1
            else:
                self.counters.unparseable += 1
            return
        self._last_line_at = time.monotonic()
        self.counters.lines_good += 1
        match item:
            case p.Sample():
                self._on_sample(item)
            case p.Ack(ident):
                fut = self._acks.pop(ident, None)
                if fut is not None and not fut.done():
                    fut.set_result(item)
            case p.Done(ident):
                done = self._dones.pop(ident, None)
                if done is not None and not done.done():
                    done.set_result(None)
            case p.Event(kind, detail):
                self.counters.device_events += 1
                if kind == "RESET":
                    self._restarts_heard += 1
                    if detail.endswith(KEPT_SUFFIX):
                        self.counters.resets_counts_kept += 1
                    else:
                        self.counters.resets_counts_restarted += 1
                cause = _EVENT_CAUSES.get(kind)
                if cause is not None:
                    self._interrupt_motions(cause, f"{kind} {detail}".strip())
                elif kind in _RACK_EVENTS and detail in ("L", "R"):
                    self._interrupt_rack(detail, *_RACK_EVENTS[kind])
                self._emit(LinkEvent("device_event", f"{kind} {detail}".strip()))
            case p.Hello():
                self._on_hello(item)
            case _:
                self.counters.unparseable += 1  # a host message echoed back: not ours to obey

    def _on_sample(self, sample: p.Sample) -> None:
        self.counters.samples += 1
        if self._last_seq is not None:
            expected = (self._last_seq + 1) % p.SEQ_MODULUS
            if sample.seq != expected:
                self.counters.seq_gaps += 1
                self.counters.samples_missed += (sample.seq - expected) % p.SEQ_MODULUS
        self._last_seq = sample.seq
        self.latest_sample = sample
        for _, on_sample in tuple(self._hooks):
            if on_sample is not None:
                try:
                    on_sample(sample)
                except Exception:
                    log.exception("rig %s: a sample hook failed", self.opener.description)
        self._heard_before = True
        self._counts_heard.set()  # after the hooks: a latch they engaged holds what waited
        self._samples.publish(sample)

    def _on_hello(self, hello: p.Hello) -> None:
        rebooted = self._connected.is_set()
        self.hello = hello
        self._last_seq = None
        self._hello_seen.set()
        self._restarts_heard += 1
        if rebooted:
            # An unsolicited HELLO while connected means the board restarted under us.
            self.counters.firmware_resets += 1
            self._counts_heard.clear()
            self._interrupt_motions(InterruptCause.RESET, "firmware reset")
            log.warning("rig %s: firmware restarted (HELLO while connected)",
                        self.opener.description)
            self._emit(LinkEvent("firmware_reset", hello.name))

    def _refused_unarmed(self, what: str) -> MotionInterrupted:
        """The firmware refused a motion as unarmed: it restarted without its counts. Heard of
        (a HELLO or EVT RESET that no ARM's ACK has answered yet: the refusal of a motion sent
        before an ARM comes ahead of the ARM's ACK), that restart is being dealt with; unheard
        (both lines lost), it is dealt with now as an unsolicited HELLO and an EVT RESET that
        lost the counts would be: the reset watch latches if a tendon may be pulled."""
        if self._armed_for == self._restarts_heard:
            self._restarts_heard += 1
            self.counters.firmware_resets += 1
            self._counts_heard.clear()
            self._interrupt_motions(InterruptCause.RESET, "firmware reset")
            log.warning("rig %s: refused %s as unarmed: the firmware restarted without its "
                        "counts, and its HELLO and EVT RESET were not heard",
                        self.opener.description, what)
            self._emit(LinkEvent("firmware_reset", "unheard"))
            self._emit(LinkEvent("device_event", f"RESET {UNHEARD_RESET}"))
        return MotionInterrupted(InterruptCause.RESET, f"{what} refused: the rig restarted "
                                 "without its counts before it arrived")

    async def _arm_if_wanted(self, what: str) -> None:
        """ARM the firmware before ``what`` if a HELLO or EVT RESET came since the last ARM.
        The ARM's ACK comes after every line the rig sent before it: a restart on the way shows
        as a new wish to arm (or the latch it engaged), and ``what`` is then not sent."""
        if "arm" not in self.caps:
            return
        async with self._arm_lock:
            heard = self._restarts_heard
            if self._armed_for == heard:
                return
            await self._command(p.Arm(self._new_id()), "ARM")
            self._armed_for = heard
        self._check_interlock(what)
        if self._restarts_heard != heard or (self._heard_before
                                             and not self._counts_heard.is_set()):
            raise MotionInterrupted(InterruptCause.RESET, f"{what} not sent: the rig restarted "
                                    "while it was armed")

    def _interrupt_rack(self, side: str, cause: InterruptCause, why: str) -> None:
        """The firmware ends a rack's SLIDE or HOME with an event instead of its DONE: the
        command waiting on that rack (or on both racks) ends now, not at its timeout."""
        for channel in (f"rack{side}", "rackB"):
            ident = self._motion_by_actuator.get(channel)
            done = None if ident is None else self._dones.pop(ident, None)
            if done is not None and not done.done():
                done.set_exception(MotionInterrupted(cause, f"rack {side} {why}"))

    def _interrupt_motions(self, cause: InterruptCause, why: str) -> None:
        for fut in self._dones.values():
            if not fut.done():
                fut.set_exception(MotionInterrupted(cause, why))
        self._dones.clear()
        self._motion_by_actuator.clear()

    # --- outgoing -----------------------------------------------------------------------------

    def _new_id(self) -> int:
        self._next_id = self._next_id % _ID_WRAP + 1
        return self._next_id

    async def _write(self, data: bytes) -> None:
        port = self._port
        if port is None:
            raise LinkDown(f"rig at {self.opener.description} is not connected")
        await port.write(data)

    async def _command(self, message: p.HostMessage, what: str) -> p.Ack:
        if not self.connected:
            raise LinkDown(f"cannot send {what}: rig at {self.opener.description} not connected")
        ident = getattr(message, "id")  # noqa: B009 - every command carries an id
        fut: asyncio.Future[p.Ack] = asyncio.get_running_loop().create_future()
        self._acks[ident] = fut
        try:
            self.counters.commands_sent += 1
            await self._write(p.encode(message))
            try:
                async with asyncio.timeout(self.timing.ack_timeout_s):
                    ack = await fut
            except TimeoutError:
                self.counters.command_timeouts += 1
                raise CommandTimeout(
                    f"no ACK for {what} (id {ident}) from {self.opener.description} "
                    f"within {self.timing.ack_timeout_s} s"
                ) from None
        except PortClosed as exc:
            raise LinkDown(f"link lost while sending {what}: {exc}") from exc
        finally:
            self._acks.pop(ident, None)
        if not ack.ok:
            self.counters.command_errors += 1
            raise CommandRejected(what, ack.reason)
        return ack

    async def _motion(
        self, message: p.Move | p.Slide | p.Home, channel: str, wait: bool, timeout_s: float
    ) -> None:
        what = p.body_of(message)
        await self._arm_if_wanted(what)
        done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._dones[message.id] = done
        try:
            try:
                await self._command(message, what)
            except CommandRejected as exc:
                if exc.reason == p.UNARMED_REASON:
                    raise self._refused_unarmed(what) from exc
                raise
            previous = self._motion_by_actuator.get(channel)
            if previous is not None and previous in self._dones:
                self._dones.pop(previous).set_exception(
                    MotionInterrupted(InterruptCause.SUPERSEDED, f"{what}, which superseded it")
                )
            self._motion_by_actuator[channel] = message.id
            if not wait:
                done.cancel()
                return
            try:
                async with asyncio.timeout(timeout_s):
                    await done
            except TimeoutError:
                self.counters.command_timeouts += 1
                raise DoneTimeout(
                    f"no DONE for {what} from {self.opener.description} within {timeout_s} s"
                ) from None
        finally:
            self._dones.pop(message.id, None)
            if self._motion_by_actuator.get(channel) == message.id:
                del self._motion_by_actuator[channel]
            if not done.done():
                done.cancel()
            elif not done.cancelled():
                done.exception()  # mark retrieved: an interrupted motion nobody awaited is fine


_RACK_EVENTS = {
    "LIMIT": (InterruptCause.LIMIT, "stopped at its channel's end short of the target"),
    "HOME": (InterruptCause.HOME_MISSED, "did not find its home switch"),
}
_EVENT_CAUSES = {"ESTOP": InterruptCause.ESTOP, "WATCHDOG": InterruptCause.WATCHDOG,
                 "RESET": InterruptCause.RESET}


async def _first_completed(tasks: set[asyncio.Task[None]]) -> None:
    """Wait for the first task to finish; re-raise its error if it failed."""
    done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for task in done:
        task.result()
