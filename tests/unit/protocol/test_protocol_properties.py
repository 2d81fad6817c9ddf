"""Hypothesis properties of the decoder: it never raises, and valid frames survive noise."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from cdmsense import protocol as p

ids = st.integers(0, 2**31 - 1)
steps = st.integers(0, 1440)
adc = st.one_of(st.integers(0, 1023),
                st.floats(0, 1023, allow_nan=False).map(lambda v: round(v, 3)))
field = st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E,
                                       blacklist_characters="$*,+"), min_size=1, max_size=12)

device_messages = st.one_of(
    st.builds(p.Hello, field, field, st.just(1), st.lists(field, max_size=3).map(tuple)),
    st.builds(p.Sample, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), adc, adc,
              st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1), steps, steps,
              st.integers(0, 31)),
    st.builds(p.Ack, ids, st.just(True)),
    st.builds(p.Ack, ids, st.just(False), field),
    st.builds(p.Done, ids),
    st.builds(p.Event, st.sampled_from(sorted(p.EVENT_KINDS)), field),
)
host_messages = st.one_of(
    st.just(p.HelloRequest()),
    st.builds(p.Move, ids, st.sampled_from(["A", "B"]), steps),
    st.builds(p.Stop, ids),
    st.builds(p.Zero, ids),
    st.builds(p.Rate, ids, st.integers(1, 500)),
    st.builds(p.Slide, ids, st.sampled_from(["L", "R", "B"]), st.integers(-10_000, 10_000)),
    st.builds(p.Home, ids, st.sampled_from(["L", "R", "B"])),
    st.builds(p.Ping, ids),
    st.builds(p.Arm, ids),
)


@given(st.binary(max_size=2048))
def test_arbitrary_bytes_never_raise(data: bytes) -> None:
    for direction in ("device", "host"):
        out = p.LineDecoder(direction).feed(data)  # type: ignore[arg-type]
        assert all(isinstance(o, p.LineError | p.Hello | p.Sample | p.Ack | p.Done | p.Event
                              | p.HelloRequest | p.Move | p.Stop | p.Zero | p.Rate | p.Slide
                              | p.Home | p.Ping | p.Arm) for o in out)


@given(device_messages)
def test_device_round_trip(message: p.DeviceMessage) -> None:
    assert p.LineDecoder("device").feed(p.encode(message)) == [message]


@given(host_messages)
def test_host_round_trip(message: p.HostMessage) -> None:
    assert p.LineDecoder("host").feed(p.encode(message)) == [message]


@settings(max_examples=300)
@given(st.binary(max_size=300), device_messages, st.binary(max_size=300))
def test_valid_frame_survives_noise_around_it(before: bytes, message: p.DeviceMessage,
                                              after: bytes) -> None:
    decoder = p.LineDecoder("device")
    out = decoder.feed(before + p.encode(message) + after)
    assert message in out


@given(st.lists(device_messages, min_size=1, max_size=20), st.integers(1, 64))
def test_chunking_does_not_matter(messages: list[p.DeviceMessage], chunk: int) -> None:
    stream = b"".join(p.encode(m) for m in messages)
    decoder = p.LineDecoder("device")
    out: list[object] = []
    for i in range(0, len(stream), chunk):
        out += decoder.feed(stream[i : i + chunk])
    assert out == messages
