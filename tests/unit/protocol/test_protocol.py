"""Protocol v1: the CRC check value, round trips for every message, and the framing rules."""

from __future__ import annotations

import pytest

from cdmsense import protocol as p

DEVICE_MESSAGES: list[p.DeviceMessage] = [
    p.Hello("cdm-rig", "1.2.0", 1, ("slide",)),
    p.Hello("cdm-rig", "1.2.0", 1, ()),
    p.Hello("cdm-rig", "1.2.0", 1, ("slide", "joystick")),
    p.Sample(0, 0, 512, 498.25, 0, 0, 0, 0, 0),
    p.Sample(2**32 - 1, 123456, 1023, 0, -1500, 2200, 1440, 0, p.FLAG_MOVING | p.FLAG_ESTOP),
    p.Ack(7, True),
    p.Ack(8, False, "target out of range"),
    p.Done(9),
    p.Event("ESTOP", "host"),
    p.Event("WATCHDOG", "no host line for 2 s"),
    p.Event("LIMIT", "A"),
    p.Event("RESET", ""),
    p.Event("HOME", "L"),
]

HOST_MESSAGES: list[p.HostMessage] = [
    p.HelloRequest(),
    p.Move(1, "A", 720),
    p.Move(2, "B", 0),
    p.Stop(3),
    p.Zero(4),
    p.Rate(5, 200),
    p.Slide(6, "L", 884),
    p.Slide(7, "B", -20),
    p.Home(9, "R"),
    p.Ping(8),
    p.Arm(10),
]


def test_crc_check_value() -> None:
    assert p.crc16(b"123456789") == 0x29B1


def test_documented_example_lines() -> None:
    # These lines appear in docs/protocol.md for firmware authors to check against.
    assert p.encode(p.HelloRequest()) == b"$HELLO*" + f"{p.crc16(b'HELLO'):04X}".encode() + b"\n"
    assert p.frame("123456789") == b"$123456789*29B1\n"


@pytest.mark.parametrize("message", DEVICE_MESSAGES, ids=repr)
def test_device_round_trip(message: p.DeviceMessage) -> None:
    decoded = p.LineDecoder("device").feed(p.encode(message))
    assert decoded == [message]


@pytest.mark.parametrize("message", HOST_MESSAGES, ids=repr)
def test_host_round_trip(message: p.HostMessage) -> None:
    decoded = p.LineDecoder("host").feed(p.encode(message))
    assert decoded == [message]


def test_crlf_is_accepted() -> None:
    line = p.encode(p.Done(3)).replace(b"\n", b"\r\n")
    assert p.LineDecoder().feed(line) == [p.Done(3)]


def test_bad_crc_is_reported_as_crc() -> None:
    line = bytearray(p.encode(p.Done(3)))
    line[-2] = ord("0") if line[-2] != ord("0") else ord("1")
    (result,) = p.LineDecoder().feed(bytes(line))
    assert isinstance(result, p.LineError) and result.kind == "crc"


def test_lowercase_crc_is_a_framing_error() -> None:
    line = p.encode(p.Done(10)).decode().lower().replace("$done", "$DONE").encode()
    (result,) = p.LineDecoder().feed(line)
    assert isinstance(result, p.LineError)


@pytest.mark.parametrize(
    "body",
    [
        "S,1,2,3",  # too few fields
        "S,1,2,x,4,5,6,7,8,0",  # rl not a number
        "S,1,2,nan,4,5,6,7,8,0",  # not finite
        "S,-1,2,3,4,5,6,7,8,0",  # negative seq
        "ACK,1,MAYBE",
        "ACK,x,OK",
        "EVT,EXPLODE,now",
        "WHAT,1",
        "HELLO,,1.0,1",
    ],
)
def test_malformed_bodies_are_parse_errors(body: str) -> None:
    (result,) = p.LineDecoder().feed(p.frame(body))
    assert isinstance(result, p.LineError) and result.kind == "parse"


def test_host_commands_with_bad_fields() -> None:
    decoder = p.LineDecoder("host")
    for body in ("MOVE,1,C,10", "SLIDE,1,X,3", "RATE,1", "PING", "STOP,a"):
        (result,) = decoder.feed(p.frame(body))
        assert isinstance(result, p.LineError), body


def test_split_across_chunks() -> None:
    line = p.encode(p.Sample(5, 10, 1.5, 2.5, 3, 4, 5, 6, 1))
    decoder = p.LineDecoder()
    out = []
    for i in range(len(line)):
        out += decoder.feed(line[i : i + 1])
    assert out == [p.Sample(5, 10, 1.5, 2.5, 3, 4, 5, 6, 1)]


def test_a_dollar_restarts_the_frame() -> None:
    decoder = p.LineDecoder()
    out = decoder.feed(b"$S,1,2,3" + p.encode(p.Done(1)))
    assert out[-1] == p.Done(1)
    assert isinstance(out[0], p.LineError)


def test_runaway_line_is_bounded() -> None:
    decoder = p.LineDecoder()
    out = decoder.feed(b"$" + b"A" * 10_000 + b"\n" + p.encode(p.Done(2)))
    assert out[-1] == p.Done(2)
    assert any(isinstance(o, p.LineError) for o in out)


def test_encoder_refuses_reserved_characters() -> None:
    with pytest.raises(p.ProtocolError):
        p.encode(p.Event("ESTOP", "a,b"))
    with pytest.raises(p.ProtocolError):
        p.encode(p.Sample(0, 0, float("nan"), 0, 0, 0, 0, 0, 0))


def test_sample_flags() -> None:
    s = p.Sample(0, 0, 0, 0, 0, 0, 0, 0, p.FLAG_MOVING | p.FLAG_WATCHDOG)
    assert s.moving and s.watchdog_tripped and not s.estopped


def test_decimal_formatting_is_compact() -> None:
    assert b",512.25," in p.encode(p.Sample(0, 0, 512.25, 3, 0, 0, 0, 0, 0))
    assert b",3," in p.encode(p.Sample(0, 0, 512.25, 3.0, 0, 0, 0, 0, 0))


def test_every_example_line_in_the_docs_decodes() -> None:
    from pathlib import Path

    doc = (Path(__file__).parents[3] / "docs" / "protocol.md").read_text()
    # Each example row: | host → device | `$…` | (decoded as the side that receives it).
    rows = [(part.split("|")[1].strip(), part.split("`")[1]) for part in doc.splitlines()
            if part.startswith("| host") or part.startswith("| device")]
    rows = [(sender, line) for sender, line in rows if line.startswith("$")]
    assert len(rows) >= 14
    for sender, line in rows:
        direction = "host" if sender.startswith("host") else "device"
        (decoded,) = p.LineDecoder(direction).feed(line.encode() + b"\n")
        assert not isinstance(decoded, p.LineError), line
        assert p.encode(decoded) == line.encode() + b"\n"
