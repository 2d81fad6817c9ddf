"""docs/foxglove.md: "Every trial is recorded" — also after the disk was full once.

The real daemon on a 24 MB tmpfs only it sees (``support.private_disk``): a trial runs, the
disk is filled under it (the trial fails with the cause, as docs/reliability.md says), room is
made again, and the next trial must have a recording that reads back with its samples and
rows. On 732e151 the recorder's writing thread died at the first chunk it could not flush
(an ``OSError`` outside its per-item guard, a traceback on stderr and nothing in the log):
no trial was recorded again until a restart (the next one's ``/mcap`` was 404 while the
status listed its file as open), and ``/api/status`` said nothing was wrong (``errors`` 0).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import httpx
import pytest
from mcap.reader import make_reader

from cdmsense.protocol import Sample
from cdmsense.recording.encode import Encoder
from cdmsense.recording.files import CloseFile, FileWriterThread, Item, OpenFile
from support.daemon import SHORT_TRIAL, connected, rows_of, running_daemon, wait_until
from support.disk import fill
from support.private_disk import private_disk_or_skip, seen_by

LONG_TRIAL = {"section": 1, **SHORT_TRIAL, "max_steps": 1440, "direction": "both"}  # 578 rows
FINAL = ("completed", "failed", "aborted", "interrupted")


def trial(client: httpx.Client, trial_id: int) -> dict[str, Any]:
    body: dict[str, Any] = client.get(f"/api/trials/{trial_id}").json()
    return body


def recording(client: httpx.Client) -> dict[str, Any]:
    body: dict[str, Any] = client.get("/api/status").json()["recording"]
    return body


def topics_in(data: bytes) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _schema, channel, _message in make_reader(io.BytesIO(data)).iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.mark.slow
def test_a_full_disk_under_a_recording_stops_no_later_trial_from_being_recorded(
        tmp_path: Path) -> None:
    mount, wrapper = private_disk_or_skip(tmp_path)
    with running_daemon(mount / "data", "--rig", "sim", "--record", wrapper=wrapper) as daemon, \
            daemon.client() as client:
        disk = seen_by(daemon.proc.pid, mount)
        assert wait_until(lambda: connected(client), 20)
        first = client.post("/api/trials", json=LONG_TRIAL, headers=daemon.auth).json()["id"]
        assert wait_until(lambda: len(rows_of(client, first)) >= 5, 60, 0.02)
        filler = fill(disk)
        try:
            assert wait_until(lambda: trial(client, first)["state"] in FINAL, 30, 0.05)
            # The store gave up its reserve to record the trial's end; a disk that stays full
            # (another program writing) takes that too: the run's recording meets it within
            # a second (a chunk is flushed at least every second).
            more = fill(disk / "data")
            try:
                assert wait_until(lambda: recording(client).get("files_failed", 0) >= 1, 10, 0.1), \
                    recording(client)
                assert "No space left" in recording(client)["last_error"]
                assert client.get("/api/health").json()["status"] == "ok"
            finally:
                more.unlink()
        finally:
            filler.unlink()
        assert trial(client, first)["state"] == "failed", trial(client, first)

        second = client.post("/api/trials", json={"section": 1, **SHORT_TRIAL},
                             headers=daemon.auth).json()["id"]
        assert wait_until(lambda: trial(client, second)["state"] in FINAL, 60, 0.05)
        assert trial(client, second)["state"] == "completed", trial(client, second)
        # Its file is finished (written by the thread, not left open) and reads back whole.
        assert wait_until(lambda: f"trial-{second}" not in recording(client)["open"], 10, 0.1)
        got = client.get(f"/api/trials/{second}/mcap")
        assert got.status_code == 200, (got.status_code, got.text[:200], recording(client))
        counts = topics_in(got.content)
        assert counts.get("/rig/sample", 0) > 0, counts
        assert counts.get("/trial/row", 0) == len(rows_of(client, second)) == 21, counts
        assert "Traceback" not in daemon.log_text(), daemon.log_text()[-3000:]
        # Said once per file, with the file and the cause (the run's file, and the first
        # trial's too when a flush came before the store gave up its reserve).
        stopped = [line for line in daemon.output if "stopped at" in line]
        files = [line.split("recording ", 1)[1].split(" ", 1)[0] for line in stopped]
        assert stopped and len(files) == len(set(files)), stopped
        assert all("the disk is full" in line for line in stopped), stopped


def samples(writer: FileWriterThread, n: int) -> None:
    for i in range(n):
        writer.put(Item("sample", 1_000_000 * (i + 1),
                        Sample(i, i, 500.0, 510.0, 0, 0, i, 0, 0)))


def test_a_file_the_disk_refuses_mid_way_leaves_the_writer_recording_the_next_one(
        tmp_path: Path) -> None:
    """The same in-process, fast: the first file's descriptor is pointed at /dev/full (every
    write ENOSPC) once it is open, as a disk that fills under it."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system (Linux has it); the tmpfs test above "
                    "covers the same path")
    writer = FileWriterThread(Encoder(0.02), flush_interval_s=0.05)
    writer.start()
    try:
        writer.control(OpenFile("refused", tmp_path / "refused.mcap", {"mm_per_count": 0.02}))
        assert wait_until(lambda: "refused" in writer._files, 10)
        full = os.open("/dev/full", os.O_WRONLY)
        try:
            os.dup2(full, writer._files["refused"].stream.fileno())
        finally:
            os.close(full)
        samples(writer, 20)
        assert wait_until(lambda: "refused" not in writer._files, 10)  # its next chunk flush
        good = tmp_path / "good.mcap"
        writer.control(OpenFile("good", good, {"mm_per_count": 0.02}))
        samples(writer, 50)
        writer.control(CloseFile("good"))
        assert wait_until(lambda: "good" not in writer.open_paths and writer.pending == 0, 10)
    finally:
        writer.stop()
    assert writer.failed == 1 and "refused" not in writer.open_paths
    assert writer.last_error is not None and "No space left" in writer.last_error
    counts = topics_in(good.read_bytes())
    assert counts.get("/rig/sample") == 50, counts
