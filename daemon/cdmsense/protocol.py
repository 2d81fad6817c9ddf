"""Serial protocol v1 between the rig firmware and the host, without any I/O.

Every line is ``$`` BODY ``*`` CRC ``\\n``: BODY is comma-separated ASCII fields, the first the
message type; CRC is CRC-16/CCITT-FALSE of the BODY bytes as four upper-case hex digits. ``\\r\\n``
is accepted. This module turns typed messages into lines and bytes back into typed messages; the
transports around it stay thin. See ``docs/protocol.md``.
"""

from __future__ import annotations

import binascii
import math
from dataclasses import dataclass
from typing import Literal

from cdmsense.geometry import MAX_STEPS

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 256
MIN_TARGET_STEPS = 0
MAX_TARGET_STEPS = MAX_STEPS  # the wire bound is the rig's range
MIN_RATE_HZ = 1
MAX_RATE_HZ = 500
SEQ_MODULUS = 2**32

FLAG_MOVING = 1 << 0
FLAG_ESTOP = 1 << 1
FLAG_WATCHDOG = 1 << 2
# Added compatibly (firmware with the ``home`` capability; older hosts ignore the bits): the
# rack's encoder counts from its home switch (set by HOME, cleared by ZERO and at boot).
FLAG_HOMED_L = 1 << 3
FLAG_HOMED_R = 1 << 4

Actuator = Literal["A", "B"]
Side = Literal["L", "R", "B"]
EventKind = Literal["ESTOP", "WATCHDOG", "LIMIT", "RESET", "HOME"]
# HOME (``EVT HOME,L`` or ``R``: that rack's homing found no switch) is only ever sent in answer
# to a HOME command, which a host sends only to firmware announcing the ``home`` capability.
EVENT_KINDS: frozenset[str] = frozenset({"ESTOP", "WATCHDOG", "LIMIT", "RESET", "HOME"})
# A SLIDE target's wire bound, encoder counts: as the rig firmware's (config.h); the channel's
# ends, not this bound, stop a rack (``EVT LIMIT``), wherever the encoders were zeroed.
# The reason of the ACK that refuses a MOVE, SLIDE or HOME after a restart that lost the counts,
# before the host's ARM (or HELLO request): the firmware says it restarted, whether or not its
# HELLO and EVT RESET were heard.
UNARMED_REASON = "unarmed"
MIN_RACK_COUNT = -20000
MAX_RACK_COUNT = 20000


def crc16(body: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); ``crc16(b"123456789") == 0x29B1``."""
    return binascii.crc_hqx(body, 0xFFFF)


# --- device -> host -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Hello:
    """Identification, sent at boot and in answer to the host's HELLO."""

    name: str
    fw_version: str
    protocol: int = PROTOCOL_VERSION
    caps: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Sample:
    """One sample: RFS ADC values, encoder counts, actuator steps and status flags."""

    seq: int
    t_ms: int
    rl: float
    rr: float
    el: int
    er: int
    ma: int
    mb: int
    flags: int = 0

    @property
    def moving(self) -> bool:
        return bool(self.flags & FLAG_MOVING)

    @property
    def estopped(self) -> bool:
        return bool(self.flags & FLAG_ESTOP)

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.flags & FLAG_WATCHDOG)

    @property
    def homed_l(self) -> bool:
        """The left encoder counts from the left rack's home switch."""
        return bool(self.flags & FLAG_HOMED_L)

    @property
    def homed_r(self) -> bool:
        return bool(self.flags & FLAG_HOMED_R)


@dataclass(frozen=True, slots=True)
class Ack:
    """Answer to a host command: ``ok`` or an error with its reason."""

    id: int
    ok: bool
    reason: str = ""


@dataclass(frozen=True, slots=True)
class Done:
    """A MOVE or SLIDE with this id has reached its target."""

    id: int


@dataclass(frozen=True, slots=True)
class Event:
    """An unsolicited event: ESTOP, WATCHDOG, LIMIT or RESET."""

    kind: str
    detail: str = ""


DeviceMessage = Hello | Sample | Ack | Done | Event

# --- host -> device -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HelloRequest:
    """Ask the device to identify itself."""


@dataclass(frozen=True, slots=True)
class Move:
    id: int
    actuator: Actuator
    target: int


@dataclass(frozen=True, slots=True)
class Stop:
    id: int


@dataclass(frozen=True, slots=True)
class Zero:
    id: int


@dataclass(frozen=True, slots=True)
class Rate:
    id: int
    hz: int


@dataclass(frozen=True, slots=True)
class Slide:
    id: int
    side: Side
    target: int


@dataclass(frozen=True, slots=True)
class Home:
    """Only with the ``home`` capability: drive rack(s) ``L``, ``R`` or ``B`` back until the
    home switch closes, make that position encoder count 0; DONE when every rack is homed."""

    id: int
    side: Side


@dataclass(frozen=True, slots=True)
class Ping:
    id: int


@dataclass(frozen=True, slots=True)
class Arm:
    """Only with the ``arm`` capability: the host has heard the rig's restart and decided on it;
    after a restart that lost its counts the firmware refuses MOVE, SLIDE and HOME
    (``ACK id,ERR,unarmed``) until this (or a HELLO request) comes."""

    id: int


HostMessage = HelloRequest | Move | Stop | Zero | Rate | Slide | Home | Ping | Arm
Message = DeviceMessage | HostMessage


@dataclass(frozen=True, slots=True)
class LineError:
    """A line that was skipped. ``kind`` is ``crc`` (checksum mismatch) or ``parse``."""

    kind: Literal["crc", "parse"]
    reason: str
    line: bytes


class ProtocolError(ValueError):
    """A body that is framed correctly but does not hold a valid message."""


# --- encoding -------------------------------------------------------------------------------


def _format_number(value: float) -> str:
    if not math.isfinite(value):
        raise ProtocolError(f"cannot encode non-finite number {value!r}")
    if float(value).is_integer():
        return str(int(value))
    return f"{value:.3f}".rstrip("0").rstrip(".")


def _check_field(text: str) -> str:
    if any(c in text for c in "$*,\r\n") or not text.isascii() or not text.isprintable():
        raise ProtocolError(f"field {text!r} holds a character the protocol reserves")
    return text


def body_of(message: Message) -> str:
    """The BODY of a message (without ``$``, CRC and newline)."""
    fields: list[str]
    match message:
        case Hello(name, fw, proto, caps):
            fields = ["HELLO", _check_field(name), _check_field(fw), str(proto)]
            if caps:
                fields.append("+".join(_check_field(c) for c in caps))
        case Sample(seq, t_ms, rl, rr, el, er, ma, mb, flags):
            fields = ["S", str(seq % SEQ_MODULUS), str(t_ms), _format_number(rl),
                      _format_number(rr), str(el), str(er), str(ma), str(mb), str(flags)]
        case Ack(ident, ok, reason):
            fields = ["ACK", str(ident), "OK"] if ok else ["ACK", str(ident), "ERR",
                                                          _check_field(reason or "error")]
        case Done(ident):
            fields = ["DONE", str(ident)]
        case Event(kind, detail):
            fields = ["EVT", _check_field(kind), _check_field(detail)]
        case HelloRequest():
            fields = ["HELLO"]
        case Move(ident, actuator, target):
            fields = ["MOVE", str(ident), actuator, str(target)]
        case Stop(ident):
            fields = ["STOP", str(ident)]
        case Zero(ident):
            fields = ["ZERO", str(ident)]
        case Rate(ident, hz):
            fields = ["RATE", str(ident), str(hz)]
        case Slide(ident, side, target):
            fields = ["SLIDE", str(ident), side, str(target)]
        case Home(ident, side):
            fields = ["HOME", str(ident), side]
        case Ping(ident):
            fields = ["PING", str(ident)]
        case Arm(ident):
            fields = ["ARM", str(ident)]
        case _:
            raise ProtocolError(f"not a protocol message: {message!r}")
    return ",".join(fields)


def frame(body: str) -> bytes:
    """Wrap a BODY into a complete line: ``$BODY*CRC\\n``."""
    raw = body.encode("ascii")
    return b"$" + raw + b"*" + f"{crc16(raw):04X}".encode() + b"\n"


def encode(message: Message) -> bytes:
    """The complete line for a message."""
    return frame(body_of(message))


# --- decoding -------------------------------------------------------------------------------


def _int(text: str, what: str, lo: int | None = None, hi: int | None = None) -> int:
    if not text or not (text.isdigit() or (text[0] == "-" and text[1:].isdigit())):
        raise ProtocolError(f"{what} {text!r} is not an integer")
    value = int(text)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ProtocolError(f"{what} {value} outside {lo}..{hi}")
    return value


def _float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ProtocolError(f"{what} {text!r} is not a number") from None
    if not math.isfinite(value) or "_" in text:
        raise ProtocolError(f"{what} {text!r} is not a finite number")
    return value


def _arity(fields: list[str], *counts: int) -> None:
    if len(fields) - 1 not in counts:
        want = " or ".join(str(c) for c in counts)
        raise ProtocolError(f"{fields[0]} takes {want} fields, got {len(fields) - 1}")


_ID_MAX = 2**31 - 1


def decode_device_body(body: str) -> DeviceMessage:
    """Parse the BODY of a device -> host line; raises ProtocolError."""
    fields = body.split(",")
    kind = fields[0]
    if kind == "S":
        _arity(fields, 9)
        _, seq, t_ms, rl, rr, el, er, ma, mb, flags = fields
        return Sample(
            seq=_int(seq, "seq", 0, SEQ_MODULUS - 1),
            t_ms=_int(t_ms, "t_ms", 0, SEQ_MODULUS - 1),
            rl=_float(rl, "rl"),
            rr=_float(rr, "rr"),
            el=_int(el, "el"),
            er=_int(er, "er"),
            ma=_int(ma, "ma"),
            mb=_int(mb, "mb"),
            flags=_int(flags, "flags", 0, 255),
        )
    if kind == "HELLO":
        _arity(fields, 3, 4)
        caps = tuple(c for c in fields[4].split("+") if c) if len(fields) == 5 else ()
        if not fields[1]:
            raise ProtocolError("HELLO without a name")
        return Hello(fields[1], fields[2], _int(fields[3], "protocol", 0), caps)
    if kind == "ACK":
        _arity(fields, 2, 3)
        ident = _int(fields[1], "id", 0, _ID_MAX)
        if fields[2] == "OK" and len(fields) == 3:
            return Ack(ident, True)
        if fields[2] == "ERR":
            return Ack(ident, False, fields[3] if len(fields) == 4 else "")
        raise ProtocolError(f"ACK status {fields[2]!r} is neither OK nor ERR with a reason")
    if kind == "DONE":
        _arity(fields, 1)
        return Done(_int(fields[1], "id", 0, _ID_MAX))
    if kind == "EVT":
        _arity(fields, 1, 2)
        if fields[1] not in EVENT_KINDS:
            raise ProtocolError(f"unknown event kind {fields[1]!r}")
        return Event(fields[1], fields[2] if len(fields) == 3 else "")
    raise ProtocolError(f"unknown device message type {kind!r}")


_ID_ONLY: dict[str, type[Stop | Zero | Ping | Arm]] = {"STOP": Stop, "ZERO": Zero, "PING": Ping,
                                                      "ARM": Arm}


def decode_host_body(body: str) -> HostMessage:
    """Parse the BODY of a host -> device line; raises ProtocolError."""
    fields = body.split(",")
    kind = fields[0]
    if kind == "HELLO":
        _arity(fields, 0)
        return HelloRequest()
    if kind in _ID_ONLY:
        _arity(fields, 1)
        return _ID_ONLY[kind](_int(fields[1], "id", 0, _ID_MAX))
    if kind == "MOVE":
        _arity(fields, 3)
        if fields[2] not in ("A", "B"):
            raise ProtocolError(f"actuator {fields[2]!r} is neither A nor B")
        actuator: Actuator = "A" if fields[2] == "A" else "B"
        return Move(_int(fields[1], "id", 0, _ID_MAX), actuator, _int(fields[3], "target"))
    if kind == "RATE":
        _arity(fields, 2)
        return Rate(_int(fields[1], "id", 0, _ID_MAX), _int(fields[2], "hz"))
    if kind == "SLIDE":
        _arity(fields, 3)
        side = fields[2]
        if side not in ("L", "R", "B"):
            raise ProtocolError(f"side {side!r} is not L, R or B")
        return Slide(_int(fields[1], "id", 0, _ID_MAX), side, _int(fields[3], "target"))  # type: ignore[arg-type]
    if kind == "HOME":
        _arity(fields, 2)
        side = fields[2]
        if side not in ("L", "R", "B"):
            raise ProtocolError(f"side {side!r} is not L, R or B")
        return Home(_int(fields[1], "id", 0, _ID_MAX), side)  # type: ignore[arg-type]
    raise ProtocolError(f"unknown host message type {kind!r}")


def split_line(line: bytes) -> str:
    """Check the framing and CRC of one line (from ``$``, newline stripped); return its BODY.

    Raises ProtocolError for framing faults and :class:`CrcMismatch` for checksum faults.
    """
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line.startswith(b"$"):
        raise ProtocolError("line does not start with '$'")
    star = line.find(b"*")
    if star < 0:
        raise ProtocolError("line has no '*' before the CRC")
    raw, crc_text = line[1:star], line[star + 1 :]
    if len(crc_text) != 4 or any(c not in b"0123456789ABCDEF" for c in crc_text):
        raise ProtocolError(f"CRC field {crc_text!r} is not four upper-case hex digits")
    if not raw:
        raise ProtocolError("empty body")
    if any(b < 0x20 or b > 0x7E for b in raw):
        raise ProtocolError("body holds bytes outside printable ASCII")
    got, want = int(crc_text, 16), crc16(raw)
    if got != want:
        raise CrcMismatch(f"CRC {got:04X} does not match body ({want:04X})")
    return raw.decode("ascii")


class CrcMismatch(ProtocolError):
    """The line was framed correctly but its CRC does not match its body."""


class LineDecoder:
    """Incremental decoder: feed it bytes as they arrive, get messages and skipped lines back.

    It never raises on input. A ``$`` always starts a new frame, so a valid frame is recovered
    however much noise precedes it; bytes outside a frame up to a newline count as one bad line.
    ``direction`` chooses which side's messages are parsed (``device`` for what a host reads).
    """

    def __init__(self, direction: Literal["device", "host"] = "device") -> None:
        self._direction = direction
        self._buf = bytearray()
        self._in_frame = False

    def feed(self, data: bytes) -> list[DeviceMessage | HostMessage | LineError]:
        out: list[DeviceMessage | HostMessage | LineError] = []
        for byte in data:
            if byte == 0x24:  # "$"
                if self._buf.strip():
                    out.append(LineError("parse", "unterminated or noisy line", bytes(self._buf)))
                self._buf = bytearray(b"$")
                self._in_frame = True
            elif byte == 0x0A:  # "\n"
                if self._in_frame:
                    out.append(self._decode(bytes(self._buf)))
                elif self._buf.strip():
                    out.append(LineError("parse", "line without '$'", bytes(self._buf)))
                self._buf = bytearray()
                self._in_frame = False
            else:
                if len(self._buf) >= MAX_LINE_BYTES:
                    out.append(LineError("parse", "line too long", bytes(self._buf[:64])))
                    self._buf = bytearray()
                    self._in_frame = False
                    continue  # the rest of this runaway line is discarded byte by byte
                if self._in_frame or byte not in b" \t\r":
                    self._buf.append(byte)
        return out

    def _decode(self, line: bytes) -> DeviceMessage | HostMessage | LineError:
        try:
            body = split_line(line)
            if self._direction == "device":
                return decode_device_body(body)
            return decode_host_body(body)
        except CrcMismatch as exc:
            return LineError("crc", str(exc), line)
        except ProtocolError as exc:
            return LineError("parse", str(exc), line)
