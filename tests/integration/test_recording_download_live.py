"""A running trial's MCAP file downloads whole while it is being written (issue 16):
``GET /api/trials/{id}/mcap`` sends the file as it was when asked for, exactly the bytes its
Content-Length announced, and they read back with mcap's reader up to the last chunk. (The
file grows while it is sent: a download that sent what it found at the end broke the
connection and logged an ASGI exception.)"""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path

import httpx
import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Message
from mcap.stream_reader import StreamReader

from support.daemon import running_daemon, wait_until

pytestmark = pytest.mark.slow

SPEC = {"section": 2, "direction": "positive", "max_steps": 200, "increment": 10,
        "settle_s": 0.05, "samples_per_step": 4, "frames_per_step": 1}


def _messages_until_the_end(data: bytes) -> int:
    """Messages of a file read as a stream; an unfinished file simply ends (no footer yet)."""
    count = 0
    try:
        for record in StreamReader(io.BytesIO(data)).records:
            count += isinstance(record, Message)
    except EndOfFile:
        pass
    return count


def test_a_running_trial_s_recording_downloads_whole(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "sim",
                        "--record-camera-fps", "10") as daemon, daemon.client() as client:
        assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 60)
        created = client.post("/api/trials", json=SPEC, headers=daemon.auth)
        assert created.status_code == 201, created.text
        trial_id = created.json()["id"]
        got: list[tuple[int, int, int, int] | str] = []

        def download() -> None:
            try:
                with httpx.Client(base_url=daemon.base_url, timeout=60) as c:
                    r = c.get(f"/api/trials/{trial_id}/mcap")
                    got.append((r.status_code, int(r.headers.get("content-length", -1)),
                                len(r.content), _messages_until_the_end(r.content)))
            except httpx.HTTPError as exc:
                got.append(f"{type(exc).__name__}: {exc}")

        deadline = time.monotonic() + 120
        while (client.get(f"/api/trials/{trial_id}").json()["state"] in ("queued", "running")
               and time.monotonic() < deadline and len(got) < 60):
            threads = [threading.Thread(target=download) for _ in range(3)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(90)
        log = daemon.log_text()
    broken = [g for g in got if isinstance(g, str)]
    assert not broken, broken[:3]
    assert len(got) >= 6, "too few downloads while the trial ran"
    for entry in got:
        assert not isinstance(entry, str)
        status, announced, length, _messages = entry
        assert status == 200 and announced == length, entry
    # A download before the writer's first chunk reached the disk holds the header alone; the
    # later ones carry the trial's messages.
    assert any(not isinstance(e, str) and e[3] > 0 for e in got), got
    assert "Exception in ASGI application" not in log
