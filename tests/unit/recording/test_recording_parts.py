"""Pure parts of recording and replay: the row window, the timeline, the hand-off, the clock
map, the replay port's answers, and the campaign archive carrying a trial's recording."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cdmsense import protocol as p
from cdmsense.export.clockmap import ClockMap
from cdmsense.recording.encode import Encoder
from cdmsense.recording.handoff import HandOff
from cdmsense.recording.replay_port import ReplayPortOpener, TimedSample
from cdmsense.recording.timeline import Timeline
from cdmsense.store import Store
from cdmsense.trials.archive import build_archive_files
from cdmsense.trials.averaging import average_samples
from cdmsense.trials.recording_files import trial_recording_path


def _samples(n: int, start: int = 0) -> list[p.Sample]:
    return [p.Sample(start + i, 10 * i, 500.0 + (i * 37) % 11, 510.5 + i % 3, 2800 + i % 5,
                     2810, 10 * i, 0, 0) for i in range(n)]


def _row(window: list[p.Sample]) -> dict[str, object]:
    avg = average_samples(window, 0.02)
    return {"topic": "trial.row", "trial_id": 1, "row": {
        "index": 0, "n_samples": avg.n, "R_L": avg.r_l, "R_R": avg.r_r, "E_L": avg.e_l_mm,
        "E_R": avg.e_r_mm}}


def test_a_row_is_matched_to_the_samples_it_averaged() -> None:
    enc = Encoder(0.02)
    samples = _samples(60)
    for s in samples:
        list(enc.sample(0, s))
    out = list(enc.event(1, _row(samples[20:30])))
    (row,) = [json.loads(m.data) for m in out if m.topic == "/trial/row"]
    assert row["sample_seqs"] == [20, 29]


def test_a_row_is_matched_by_its_spreads_too_not_a_later_window_of_the_same_means() -> None:
    # The rig still: R_R sits at 510 but for samples 10 and 11 (509, 511). The row averaged
    # samples 10..19 (mean 510, a spread); every window of 10 from 12 on has the same means and
    # no spread, and the newest of them used to be taken: a replay then rebuilt another row.
    samples = [p.Sample(i, 10 * i, 500.0, 509.0 if i == 10 else 511.0 if i == 11 else 510.0,
                        2800, 2810, 10 * i, 0, 0) for i in range(60)]
    enc = Encoder(0.02)
    for s in samples:
        list(enc.sample(0, s))
    avg = average_samples(samples[10:20], 0.02)
    event = _row(samples[10:20])
    event["row"] = {**event["row"], "R_L_sd": avg.r_l_sd, "R_R_sd": avg.r_r_sd,  # type: ignore[dict-item]
                    "E_L_sd": avg.e_l_sd_mm, "E_R_sd": avg.e_r_sd_mm}
    (row,) = [json.loads(m.data) for m in enc.event(1, event) if m.topic == "/trial/row"]
    assert row["sample_seqs"] == [10, 19]
    assert average_samples(samples[50:60], 0.02).r_r == avg.r_r  # the trap is there


def test_a_row_waits_for_its_last_samples_then_is_matched() -> None:
    enc = Encoder(0.02)
    samples = _samples(40)
    for s in samples[:35]:
        list(enc.sample(0, s))
    assert not [m for m in enc.event(1, _row(samples[30:40])) if m.topic == "/trial/row"]
    got = [m for s in samples[35:] for m in enc.sample(2, s) if m.topic == "/trial/row"]
    assert json.loads(got[0].data)["sample_seqs"] == [30, 39]


def test_an_unmatched_row_is_written_without_a_window_when_forced() -> None:
    enc = Encoder(0.02)
    list(enc.event(1, {"topic": "trial.row", "trial_id": 1, "row": {"n_samples": 4}}))
    (row,) = list(enc.rows(2, force=True))
    assert json.loads(row.data)["sample_seqs"] is None and enc.rows_unmatched == 1


def test_timeline_pause_seek_speed() -> None:
    now = [0.0]
    tl = Timeline(1_000_000_000, 11_000_000_000, speed=2.0, clock=lambda: now[0])
    now[0] = 1.0
    assert tl.position_s() == 2.0
    tl.pause()
    now[0] = 5.0
    assert tl.position_s() == 2.0 and tl.wall_s_until(9_000_000_000) == math.inf
    tl.resume()
    tl.set_speed(4.0)
    now[0] = 6.0
    assert tl.position_s() == 6.0
    tl.seek(1.0)
    assert tl.position_s() == 1.0 and tl.generation == 1
    now[0] = 100.0
    assert tl.position_s() == 10.0 and tl.status()["ended"]
    with pytest.raises(ValueError):
        tl.seek(10.5)
    with pytest.raises(ValueError):
        tl.set_speed(0)


def test_handoff_is_bounded() -> None:
    keep = HandOff[int](2)
    assert keep.put(1) and keep.put(2) and not keep.put(3)
    newest = HandOff[int](2, drop_oldest=True)
    for i in range(5):
        newest.put(i)
    assert (newest.get(0), newest.get(0), newest.get(0)) == (3, 4, None)
    assert keep.dropped == 1 and newest.dropped == 3


@given(st.lists(st.integers(0, 5_000_000), min_size=1, max_size=50))
def test_clock_map_takes_the_least_delayed_sample(delays_ns: list[int]) -> None:
    offset = 1_700_000_000_000_000_000
    pairs = [(offset + t * 1_000_000 + d, t) for t, d in enumerate(delays_ns, start=100)]
    clock = ClockMap(pairs)
    assert clock.wall_ns(100, pairs[0][0]) == offset + 100 * 1_000_000 + min(delays_ns)


def test_clock_map_starts_again_after_a_firmware_reset() -> None:
    clock = ClockMap([(10_000_000_000, 5000), (20_000_000_000, 10)])
    assert clock.wall_ns(5000, 10_000_000_000) == 10_000_000_000
    assert clock.wall_ns(20, 20_000_000_000) == 20_000_000_000 + 10_000_000


async def test_replay_port_answers_like_firmware_and_refuses_motion() -> None:
    samples = [TimedSample(i * 1_000_000, s) for i, s in enumerate(_samples(3))]
    opener = ReplayPortOpener("x.mcap", samples, p.Hello("replay", "1"),
                              Timeline(0, 2_000_000, speed=1.0))
    port = await opener.open()
    decoder = p.LineDecoder("device")
    assert decoder.feed(await port.read()) == [p.Hello("replay", "1")]
    await port.write(p.encode(p.Move(5, "A", 100)) + p.encode(p.Ping(6))
                     + p.encode(p.Home(7, "B")) + p.encode(p.Arm(8)))
    assert decoder.feed(await port.read()) == [
        p.Ack(5, False, "replay: a recording cannot move"), p.Ack(6, True),
        p.Ack(7, False, "replay: a recording cannot move"), p.Ack(8, True)]
    got: list[object] = []
    async with asyncio.timeout(5):
        while len(got) < 3:
            got += decoder.feed(await port.read())
    assert got == [s.sample for s in samples]


def test_campaign_archive_carries_the_trials_recordings(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    campaign = store.create_campaign({}, label="c")
    trial = store.create_trial({}, section=1, direction="positive", label="", total_rows=1,
                               campaign_id=campaign.id, campaign_pos=0)
    path = trial_recording_path(tmp_path / "recordings", trial.id)
    path.parent.mkdir()
    path.write_bytes(b"\x89MCAP0\r\n-test")
    files = build_archive_files(store, campaign.id, created_at=0.0)
    store.close()
    (name,) = [n for n in files if n.startswith("mcap/")]
    assert files[name] == path.read_bytes()
    manifest = json.loads(files["manifest.json"])
    assert manifest["trials"][0]["files"]["mcap"]["path"] == name
    assert name in manifest["sha256"]
