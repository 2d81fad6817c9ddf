"""Trials and campaigns on the digital twin, through the real RigLink, sped up (the bench is
:func:`support.twin.bench`)."""

from __future__ import annotations

import asyncio
import csv
import hashlib
import io
import json
import stat
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cdmsense.store import to_csv
from cdmsense.trials import CampaignSpec, RunnerConfig, TrialSpec
from support.twin import (
    SCALE,
    SMALL,
    assert_contiguous,
    bench,
    twin_params,
    wait_rows,
    wait_state,
)


@pytest.mark.slow
async def test_a_whole_default_trial_gives_578_rows_and_a_14_column_paper_csv(
        tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        spec = TrialSpec(section=2)  # the defaults: both directions, 0..1440 by 10
        record = b.manager.submit(spec)
        done = await b.manager.wait_trial(record.id, timeout_s=60)
        assert done.state == "completed", done.reason
        rows = b.store.rows(record.id)
        assert len(rows) == 578
        for direction in ("positive", "negative"):
            steps = [r.commanded_steps for r in rows if r.direction == direction]
            assert len(steps) == 289
            assert steps == [*range(0, 1441, 10), *range(1430, -1, -10)]
        assert_contiguous(b, record.id, spec)
        assert all(r.n_samples == 10 and "no_camera" in r.flags for r in rows)
        # the bend toward A raises R_L or R_R; the encoders read the section's depth in mm
        assert abs(rows[0].e_l_mm - b.manager.config.section_depths_mm[1]) < 0.5
        assert b.twin.world.actuator_steps() == (0, 0)
        lines = list(csv.reader(io.StringIO(to_csv(rows, "paper"))))
        assert len(lines) == 579 and {len(line) for line in lines} == {14}


async def test_pause_takes_effect_at_a_step_boundary_and_resume_continues(
        tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        events = b.hub.subscribe(4096)
        spec = TrialSpec(section=1, **SMALL)
        record = b.manager.submit(spec)
        await wait_rows(b, record.id, 5)
        b.manager.pause(record.id)
        await wait_state(b, record.id, "paused")
        held = b.store.row_count(record.id)
        await asyncio.sleep(0.2)
        assert b.store.row_count(record.id) == held
        status = b.manager.trial_status(record.id).model_dump()
        assert status["reason"] == "paused by request"
        assert status["progress"] == {"done": held, "total": 41}
        b.manager.resume(record.id)
        done = await b.manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed"
        assert_contiguous(b, record.id, spec)
        topics = []
        while events.pending():
            topics.append(events.get_nowait()["topic"])
        events.close()
        assert {"trial.state", "trial.progress", "trial.row"} <= set(topics)


async def test_abort_returns_the_actuators_to_zero(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        record = b.manager.submit(TrialSpec(section=1, **SMALL))
        await wait_rows(b, record.id, 8)
        b.manager.abort(record.id)
        done = await b.manager.wait_trial(record.id, timeout_s=20)
        assert done.state == "aborted" and done.reason == "aborted by request"
        assert b.twin.world.actuator_steps() == (0, 0)
        with pytest.raises(Exception, match="cannot resume"):
            b.manager.resume(record.id)


async def test_an_estop_aborts_latches_and_leaves_the_actuators_where_they_stopped(
        tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        record = b.manager.submit(TrialSpec(section=1, **SMALL))
        await wait_rows(b, record.id, 8)
        await b.link.stop()  # a STOP the daemon did not send: the rig's own EVT ESTOP
        done = await b.manager.wait_trial(record.id, timeout_s=20)
        assert done.state == "aborted" and done.reason.startswith("e-stop"), done.reason
        assert "no homing" in done.reason
        assert b.manager.estop.engaged and b.manager.estop.status()["source"] == "firmware"
        stopped_at = b.twin.world.actuator_steps()
        assert stopped_at != (0, 0)  # no homing after an e-stop
        await b.clock.sleep(5.0)
        assert b.twin.world.actuator_steps() == stopped_at


async def test_a_pulled_cable_pauses_and_resumes_with_no_duplicate_or_missing_row(
        tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        states: list[tuple[str, str]] = []
        events = b.hub.subscribe(4096)
        spec = TrialSpec(section=3, **{**SMALL, "max_steps": 300})
        record = b.manager.submit(spec)
        await wait_rows(b, record.id, 10)
        b.twin.opener.unplug()
        await wait_state(b, record.id, "paused")
        assert "link lost" in b.manager.trial(record.id).reason
        await asyncio.sleep(0.3)
        b.twin.opener.replug("dtr")  # a board with its own supply: its counts kept
        done = await b.manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed", done.reason
        assert_contiguous(b, record.id, spec)
        while events.pending():
            e = events.get_nowait()
            if e["topic"] == "trial.state":
                states.append((e["state"], e["event"]))
        events.close()
        assert ("paused", "link_lost") in states and ("running", "resume") in states


class DoneEatingPort:
    """A cable that loses the DONE of every MOVE away from 0 (fault injection at the port)."""

    def __init__(self, port: Any) -> None:
        self._port = port
        self._eat: set[bytes] = set()
        self._partial = b""

    async def write(self, data: bytes) -> None:
        for line in data.split(b"\n"):
            fields = line.split(b"*")[0].split(b",")
            if fields[0] == b"$MOVE" and len(fields) == 4 and fields[3] != b"0":
                self._eat.add(fields[1])
        await self._port.write(data)

    async def read(self) -> bytes:
        while True:
            data = self._partial + await self._port.read()
            *lines, self._partial = data.split(b"\n")
            kept = [ln for ln in lines
                    if not (ln.startswith(b"$DONE,") and ln[6:].split(b"*")[0] in self._eat)]
            if kept:
                return b"".join(ln + b"\n" for ln in kept)

    async def close(self) -> None:
        await self._port.close()


class DoneEatingOpener:
    def __init__(self, opener: Any) -> None:
        self._opener = opener
        self.description = opener.description

    async def open(self) -> DoneEatingPort:
        return DoneEatingPort(await self._opener.open())


async def test_a_done_that_never_comes_fails_after_retries(tmp_path: Path) -> None:
    config = RunnerConfig(move_timeout_s=0.05, move_retries=2, link_backoff_s=0.02)
    async with bench(tmp_path, config=config, wrap=DoneEatingOpener) as b:
        record = b.manager.submit(TrialSpec(section=1, **SMALL))
        done = await b.manager.wait_trial(record.id, timeout_s=20)
        assert done.state == "failed"
        assert "step 1: MOVE A to 10 steps never reported DONE after 3 attempts" in done.reason
        assert done.done_rows == 1  # step 0 needs no motion
        assert "not returned" not in done.reason
        assert b.twin.world.actuator_steps() == (0, 0)


async def test_trials_run_one_after_another(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        first = b.manager.submit(TrialSpec(section=1, **{**SMALL, "max_steps": 50}))
        second = b.manager.submit(TrialSpec(section=4, **{**SMALL, "max_steps": 50,
                                                           "direction": "negative"}))
        assert b.manager.trial(second.id).state == "queued"
        done2 = await b.manager.wait_trial(second.id, timeout_s=30)
        done1 = b.manager.trial(first.id)
        assert done1.state == done2.state == "completed"
        assert done1.ended_at is not None and done2.started_at is not None
        assert done1.ended_at <= done2.started_at
        assert {r.direction for r in b.store.rows(second.id)} == {"negative"}


async def test_without_the_slide_capability_the_operator_is_prompted(tmp_path: Path) -> None:
    async with bench(tmp_path, params=twin_params(1, slide=False)) as b:
        events = b.hub.subscribe(4096)
        record = b.manager.submit(TrialSpec(section=2, **{**SMALL, "max_steps": 30}))
        async with asyncio.timeout(5):
            while True:
                e = await events.get()
                if e["topic"] == "trial.prompt":
                    break
        assert e["section"] == 2 and not e["resolved"] and "Slide both RFS" in e["message"]
        assert b.store.row_count(record.id) == 0
        counts = b.twin.firmware.params.section_depth_counts(2)
        b.twin.world.move_rack_by_hand("B", counts)
        done = await b.manager.wait_trial(record.id, timeout_s=20)
        events.close()
        assert done.state == "completed"
        first = b.store.rows(record.id)[0]
        assert abs(first.e_l_mm - counts * 0.02) <= 0.5


@dataclass(frozen=True)
class _Average:
    joints_mm: Any
    std_mm: Any
    count: int
    requested: int
    flagged: int
    flag_reasons: tuple[str, ...]


class FlakyCamera:
    """A camera double: good averages, except every third step, whose frames are flagged."""

    def __init__(self) -> None:
        self.calls = 0

    async def collect(self, n_frames: int, timeout_s: float) -> _Average:
        self.calls += 1
        await asyncio.sleep(0)
        if self.calls % 3 == 0:
            return _Average(None, None, 0, n_frames, n_frames, ("blue pair not found",))
        joints = np.arange(10, dtype=np.float64).reshape(5, 2)
        return _Average(joints, np.full((5, 2), 0.01), n_frames, n_frames, 0, ())


async def test_flagged_frames_keep_the_row_and_mark_it(tmp_path: Path) -> None:
    camera = FlakyCamera()
    async with bench(tmp_path, camera=camera) as b:
        record = b.manager.submit(TrialSpec(section=1, **{**SMALL, "max_steps": 50,
                                                           "frames_per_step": 5}))
        done = await b.manager.wait_trial(record.id, timeout_s=20)
        assert done.state == "completed"
        rows = b.store.rows(record.id)
        assert len(rows) == 11
        flagged = [r for r in rows if not r.has_ground_truth]
        assert len(flagged) == 3
        assert all(r.flags[0].startswith("camera:0/5") for r in flagged)
        good = [r for r in rows if r.has_ground_truth]
        assert all(r.n_frames == 5 and r.joints_mm[0] == (0.0, 1.0) for r in good)  # type: ignore[index]


async def test_a_stopped_daemon_interrupts_the_trial_and_resume_continues(
        tmp_path: Path) -> None:
    spec = TrialSpec(section=1, **SMALL)
    async with bench(tmp_path) as b:
        record = b.manager.submit(spec)
        await wait_rows(b, record.id, 12)
        await b.manager.stop()
        stopped = b.manager.trial(record.id)
        assert stopped.state == "interrupted" and stopped.reason
        assert b.twin.world.actuator_steps() == (0, 0)
        kept = stopped.done_rows
        assert kept >= 12
        b.manager.resume(record.id)
        assert b.manager.trial(record.id).state == "queued"
        await b.manager.start()
        done = await b.manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed"
        assert_contiguous(b, record.id, spec)


async def test_a_campaign_runs_its_trials_and_archives_them(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        spec = CampaignSpec(sections=[1, 4], repeats=1, **{**SMALL, "max_steps": 50})
        events = b.hub.subscribe(4096)
        campaign = b.manager.submit_campaign(spec)
        status = b.manager.campaign_status(campaign.id).model_dump()
        assert status["progress"]["trials_total"] == 2 and status["state"] == "queued"
        done = await b.manager.wait_campaign(campaign.id, timeout_s=30)
        assert done.state == "completed", done.reason
        progress = [e for e in (events.get_nowait() for _ in range(events.pending()))
                    if e["topic"] == "campaign.progress"]
        events.close()
        dones = [e["done"] for e in progress]
        assert dones == sorted(dones) and dones[-1] == 22 and len(dones) >= 22
        assert all(e["total"] == 22 and e["trials_total"] == 2 for e in progress)
        assert progress[-1]["trials_done"] == 2
        status = b.manager.campaign_status(campaign.id).model_dump()
        assert status["progress"] == {"trials_done": 2, "trials_total": 2, "done": 22,
                                      "total": 22}
        out = await b.manager.archive(campaign.id, tmp_path / "c.zip")
        with zipfile.ZipFile(out) as zf:
            names = set(zf.namelist())
            manifest = json.loads(zf.read("manifest.json"))
            for path, digest in manifest["sha256"].items():
                assert hashlib.sha256(zf.read(path)).hexdigest() == digest
            paper = [n for n in names if n.startswith("paper/")]
            assert len(paper) == 2
            for name in paper:
                lines = list(csv.reader(io.StringIO(zf.read(name).decode())))
                assert len(lines) == 12 and {len(line) for line in lines} == {14}
        assert len([n for n in names if n.startswith("full/")]) == 2
        assert manifest["firmware"]["name"] == "CDMSense-Twin"
        assert manifest["total_rows"] == 22
        assert manifest["software"]["name"] == "cdmsense"
        assert [t["section"] for t in manifest["trials"]] == [1, 4]
        assert manifest["complete"] is True and manifest["not_in_archive"] == []


async def test_a_campaign_pauses_resumes_and_aborts(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        spec = CampaignSpec(sections=[1, 2, 3], repeats=1, **SMALL)
        campaign = b.manager.submit_campaign(spec)
        first = b.store.trials(campaign_id=campaign.id)[0]
        await wait_rows(b, first.id, 3)
        b.manager.pause_campaign(campaign.id)
        assert b.manager.campaign(campaign.id).state == "paused"
        await wait_state(b, first.id, "paused")
        b.manager.resume_campaign(campaign.id)
        await wait_state(b, first.id, "completed", timeout_s=30)
        second = b.store.trials(campaign_id=campaign.id)[1]
        await wait_rows(b, second.id, 2)
        b.manager.abort_campaign(campaign.id)
        done = await b.manager.wait_campaign(campaign.id, timeout_s=20)
        assert done.state == "aborted"
        trials = b.store.trials(campaign_id=campaign.id)
        assert [t.state for t in trials] == ["completed", "aborted", "aborted"]
        assert b.twin.world.actuator_steps() == (0, 0)
        # The archive holds the two trials that ran (the second cut short), not the third
        # that never did; its manifest says so; the file and its members are 0644.
        out = await b.manager.archive(campaign.id, tmp_path / "aborted.zip")
        assert stat.S_IMODE(out.stat().st_mode) == 0o644
        with zipfile.ZipFile(out) as zf:
            manifest = json.loads(zf.read("manifest.json"))
            csvs = sorted(n for n in zf.namelist() if n.endswith(".csv"))
            modes = {stat.S_IMODE(i.external_attr >> 16) for i in zf.infolist()}
        assert modes == {0o644}
        assert [t["id"] for t in manifest["trials"]] == [trials[0].id, trials[1].id]
        assert all(f"trial{trials[2].id}." not in n for n in csvs) and len(csvs) == 4
        assert [t["id"] for t in manifest["not_in_archive"]] == [trials[2].id]
        assert manifest["not_in_archive"][0]["state"] == "aborted"
        assert manifest["complete"] is False and manifest["trials_in_archive"] == 2
        assert manifest["trials_in_campaign"] == 3
        assert "2 of 3 trials" in manifest["note"] and "not_in_archive" in manifest["note"]


async def test_without_auto_resume_a_dropped_link_waits_for_resume(tmp_path: Path) -> None:
    config = RunnerConfig(auto_resume=False, link_backoff_s=0.02)
    async with bench(tmp_path, config=config) as b:
        spec = TrialSpec(section=1, **SMALL)
        record = b.manager.submit(spec)
        await wait_rows(b, record.id, 5)
        b.twin.opener.unplug()
        await wait_state(b, record.id, "paused")
        b.twin.opener.replug("dtr")  # a board with its own supply: its counts kept
        await b.link.wait_connected(5)
        await asyncio.sleep(0.2)
        assert b.manager.trial(record.id).state == "paused"
        b.manager.resume(record.id)
        done = await b.manager.wait_trial(record.id, timeout_s=30)
        assert done.state == "completed"
        assert_contiguous(b, record.id, spec)


async def test_sim_dataset_writes_the_archive_and_its_csvs(tmp_path: Path) -> None:
    from cdmsense.sim.params import TwinParams
    from cdmsense.trials.simdataset import sim_dataset

    spec = CampaignSpec(sections=[1, 5], repeats=1, direction="both", max_steps=40,
                        settle_s=0.2, samples_per_step=4, frames_per_step=3)
    out = tmp_path / "dataset"
    # Bounded, inside pytest-timeout (120 s): under a heavy load this once hung for 25 min and
    # neither pytest-timeout nor SIGINT ended it; now it fails here with a TimeoutError.
    # The twin's watchdog at 300 s of twin time, 3 s real at x100, as support.twin.twin_params
    # gives the bench's (sim_dataset's own default stretches it to 0.2 s real): on a loaded
    # machine a stall of the test's loop longer than that tripped it, the e-stop latched, and
    # the campaign waited out the timeout (seen under a load average of 9).
    params = TwinParams.realistic(11, watchdog_s=300.0)
    archive = await sim_dataset(out, 11, spec, time_scale=SCALE, params=params, timeout_s=110)
    assert archive == out / "cdmsense-dataset-seed11.zip" and archive.is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["twin"]["params"]["seed"] == 11 and manifest["rig"]["kind"] == "digital twin"
    assert manifest["twin"]["units"]["rfs"]["L"]["flat_ohm"] > 0  # the rig's own units
    assert manifest["firmware"]["name"] == "CDMSense-Twin"
    assert manifest["total_rows"] == 2 * 18
    papers = sorted((out / "paper").glob("*.csv"))
    assert [p.name for p in papers] == ["01_s1_r1_trial1.csv", "02_s5_r1_trial2.csv"]
    for path in papers:
        lines = list(csv.reader(io.StringIO(path.read_text())))
        assert len(lines) == 19 and {len(line) for line in lines} == {14}
        assert all(cell != "" for line in lines[1:] for cell in line)  # ground truth present
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        assert manifest["sha256"][f"paper/{path.name}"] == digest
    assert len(list((out / "full").glob("*.csv"))) == 2


async def test_sim_dataset_held_by_the_watchdog_says_so_and_returns(tmp_path: Path) -> None:
    """A headless run has no operator to resume a held campaign: the firmware's watchdog
    tripping (a host that stalls longer than it) ends the run with the reason, at once. It
    used to wait for the campaign's end for ever, at 100 % CPU with camera truth, past
    pytest-timeout (whose exception the event loop's callbacks swallow)."""
    from cdmsense.sim.params import TwinParams
    from cdmsense.trials.simdataset import sim_dataset

    spec = CampaignSpec(sections=[1], repeats=1, direction="positive", max_steps=40,
                        settle_s=0.2, samples_per_step=4, frames_per_step=1)
    # 0.3 s of watchdog at x1 against the host's 0.5 s pings: it trips within a second.
    params = TwinParams.clean(12, watchdog_s=0.3)
    started = time.monotonic()
    with pytest.raises(RuntimeError) as raised:
        async with asyncio.timeout(60):
            await sim_dataset(tmp_path / "held", 12, spec, time_scale=1.0, params=params)
    assert time.monotonic() - started < 30
    message = str(raised.value)
    assert "watchdog" in message and ("held" in message or "could not start" in message), message
    assert not (tmp_path / "held" / "cdmsense-dataset-seed12.zip").exists()


async def test_a_resume_in_the_straighten_phase_comes_down_from_the_peak(
        tmp_path: Path) -> None:
    spec = TrialSpec(section=1, **SMALL)  # rows 21..40 straighten
    async with bench(tmp_path) as b:
        record = b.manager.submit(spec)
        await wait_rows(b, record.id, 24)
        await b.manager.stop()
        assert b.manager.trial(record.id).state == "interrupted"
        kept = b.store.row_count(record.id)
        assert 21 < kept < 41  # stopped in the straighten phase
        samples = b.link.subscribe_samples(100_000)
        b.manager.resume(record.id)
        await b.manager.start()
        done = await b.manager.wait_trial(record.id, timeout_s=30)
        seen = [samples.get_nowait().ma for _ in range(samples.pending())]
        samples.close()
        assert done.state == "completed"
        assert_contiguous(b, record.id, spec)
        assert max(seen) == 200  # it went back up to the peak before coming down again


async def test_a_queued_campaign_can_be_held_and_released(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        blocker = b.manager.submit(TrialSpec(section=1, **SMALL))
        campaign = b.manager.submit_campaign(
            CampaignSpec(sections=[2], repeats=1, **{**SMALL, "max_steps": 30}))
        assert b.manager.pause_campaign(campaign.id).state == "paused"
        await b.manager.wait_trial(blocker.id, timeout_s=30)
        await asyncio.sleep(0.1)
        (held,) = b.store.trials(campaign_id=campaign.id)
        assert held.state == "queued" and held.done_rows == 0  # it did not start
        assert b.manager.resume_campaign(campaign.id).state == "queued"
        done = await b.manager.wait_campaign(campaign.id, timeout_s=30)
        assert done.state == "completed"
