"""docs/foxglove.md: a trial resumed after a restart has its recording "carried over: the
earlier part is not lost" — also when the daemon is killed while it carries it over.

The real daemon records a trial with the twin's camera (frames make the file large, so copying
its earlier part takes a while), is killed (SIGKILL), restarted, and the trial resumed; the
moment the earlier part sits aside as ``trial-000001.mcap.previous`` to be copied into the new
file, the daemon is killed again. Restarted and resumed once more, the recording must still
hold every sample of the first run. On 732e151 the second resume moved the new, barely begun
file over ``.previous``: the first run's samples were gone.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from pathlib import Path

import httpx
import pytest

from cdmsense.recording.reader import read_recording
from support.daemon import SHORT_TRIAL, DaemonProcess, connected, rows_of, start_daemon, wait_until

pytestmark = pytest.mark.slow

ARGS = ("--rig", "sim", "--camera", "sim", "--record-camera-fps", "15")
SPEC = {"section": 1, **SHORT_TRIAL, "max_steps": 1440, "frames_per_step": 1}


def samples(path: Path) -> set[int]:
    """The samples' log times (ns): the twin's seq starts again with every daemon."""
    return {m.log_ns for m in read_recording(path, ["/rig/sample"]).messages}


def started(data: Path) -> tuple[DaemonProcess, httpx.Client]:
    daemon = start_daemon(data, *ARGS)
    client = daemon.client()
    assert wait_until(lambda: connected(client), 30)
    return daemon, client


def killed(daemon: DaemonProcess, client: httpx.Client) -> None:
    daemon.proc.send_signal(signal.SIGKILL)
    client.close()
    daemon.stop()


def test_a_kill_while_a_recording_is_carried_over_loses_none_of_its_earlier_part(
        tmp_path: Path) -> None:
    data = tmp_path / "data"
    recording = data / "recordings" / "trial-000001.mcap"
    aside = recording.with_name(recording.name + ".previous")

    daemon, client = started(data)
    trial = client.post("/api/trials", json=SPEC, headers=daemon.auth).json()["id"]
    assert wait_until(lambda: len(rows_of(client, trial)) >= 8, 60, 0.05)
    time.sleep(1.2)  # a chunk is flushed at least every second
    killed(daemon, client)
    first_run = samples(recording)
    assert len(first_run) > 100, len(first_run)

    daemon, client = started(data)
    resume = threading.Thread(target=lambda: _quietly(client, daemon, trial))
    resume.start()
    assert wait_until(aside.exists, 30, 0.0005), "the earlier part was never set aside"
    daemon.proc.send_signal(signal.SIGKILL)
    resume.join(30)
    killed(daemon, client)

    daemon, client = started(data)
    try:
        assert client.post(f"/api/trials/{trial}/resume", headers=daemon.auth).status_code == 200
        done = len(rows_of(client, trial))
        assert wait_until(lambda: len(rows_of(client, trial)) >= done + 1, 60, 0.05)
        assert client.post(f"/api/trials/{trial}/abort", headers=daemon.auth).status_code == 200
        assert wait_until(lambda: client.get(f"/api/trials/{trial}").json()["state"]
                          == "aborted", 30, 0.05)
        assert wait_until(lambda: not client.get("/api/status").json()["recording"]["open"],
                          10, 0.1)
    finally:
        client.close()
        daemon.stop()
    assert not aside.exists()
    final = read_recording(recording, ["/rig/sample"])
    assert final.complete
    kept = {m.log_ns for m in final.messages}
    assert first_run <= kept, f"{len(first_run - kept)} of the first run's {len(first_run)} " \
                              "samples are gone"


def _quietly(client: httpx.Client, daemon: DaemonProcess, trial: int) -> None:
    with contextlib.suppress(httpx.HTTPError):  # killed under it
        client.post(f"/api/trials/{trial}/resume", headers=daemon.auth)
