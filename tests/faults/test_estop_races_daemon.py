"""The e-stop and big campaigns raced from outside, on the real daemon (``cdmsense serve`` on
the twin behind a pty), with real clients on 127.0.0.1.

* A script's STOP then reset a few milliseconds apart: the reset holds. The rig answers a STOP
  with ``EVT ESTOP,host`` and its e-stop flag in the next sample (50 ms later at 20 Hz); that
  answer to the daemon's own STOP latched the daemon again after the reset.
* Two 1000-trial campaign POSTs at once (each created in worker threads, ~0.2 s): both whole,
  each in its order, their trials not interleaved. (A STOP and reset while one is created is
  raced exactly in ``test_campaign_create_races.py``: from outside, when the POST passed its
  latch check cannot be seen.)
* ``kill -9`` while a 1000-trial campaign is being written: after the restart there is either
  no campaign or the whole one, and the database is intact.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import connected, running_daemon, start_daemon, wait_until
from support.disk import integrity

pytestmark = pytest.mark.slow

BIG = {"label": "big", "depths": [10.0 + i for i in range(50)], "repeats": 20}  # 1000 trials
SAMPLE_PERIOD_S = 0.05  # the daemon's default 20 Hz


def _latch(client: httpx.Client) -> dict[str, Any]:
    latch: dict[str, Any] = client.get("/api/status").json()["estop"]
    return latch


class Post(threading.Thread):
    """POST a campaign from a thread of its own (its own connection), noting when it ended."""

    def __init__(self, base_url: str, auth: dict[str, str]) -> None:
        super().__init__(daemon=True)
        self.base_url, self.auth = base_url, auth
        self.answer: httpx.Response | None = None
        self.error: Exception | None = None
        self.ended_at = 0.0

    def run(self) -> None:
        try:
            with httpx.Client(base_url=self.base_url, timeout=60.0) as client:
                self.answer = client.post("/api/campaigns", json=BIG, headers=self.auth)
        except httpx.HTTPError as exc:  # the daemon killed under it
            self.error = exc
        self.ended_at = time.monotonic()


def test_stop_then_reset_at_once_stays_reset_and_two_big_campaigns_at_once_are_whole(
        tmp_path: Path) -> None:
    with running_daemon(tmp_path / "data", "--rig", "sim") as daemon, \
            daemon.client() as client:
        auth = daemon.auth
        assert wait_until(lambda: connected(client), 20)
        for attempt in range(4):
            # A MOVE clears the firmware's e-stop flag, so the next STOP raises it again.
            moved = client.post("/api/rig/move", headers=auth,
                                json={"actuator": "A", "target": 0, "wait": True})
            assert moved.status_code == 200, moved.text
            assert client.post("/api/rig/stop").status_code == 200
            reset = client.post("/api/rig/reset", headers=auth)
            assert reset.status_code == 200 and not reset.json()["estop"]["latched"]
            time.sleep(6 * SAMPLE_PERIOD_S)  # the rig's answer to the STOP has come
            latch = _latch(client)
            assert not latch["latched"], (attempt, latch)

        # Two 1000-trial campaigns POSTed at once: both whole, each in its order, none mixed.
        posts = [Post(daemon.base_url, auth) for _ in range(2)]
        for post in posts:
            post.start()
        for post in posts:
            post.join(60)
            assert post.answer is not None and post.answer.status_code == 201, post.error
        ids = sorted(int(post.answer.json()["id"]) for post in posts if post.answer)
        for campaign_id in ids:
            view = client.get(f"/api/campaigns/{campaign_id}").json()
            assert view["progress"]["trials_total"] == 1000
            trial_ids = [t["id"] for t in view["trials"]]
            assert trial_ids == sorted(trial_ids) and len(set(trial_ids)) == 1000
            labels = [t["label"] for t in view["trials"]]
            assert labels[:2] == ["big d10 r1", "big d11 r1"] and labels[-1] == "big d59 r20"
        first, second = (client.get(f"/api/campaigns/{i}").json()["trials"] for i in ids)
        assert max(t["id"] for t in first) < min(t["id"] for t in second)  # not interleaved
        for campaign_id in ids:
            client.post(f"/api/campaigns/{campaign_id}/abort", headers=auth)


def test_kill_9_while_a_big_campaign_is_written_leaves_none_or_all_of_it(
        tmp_path: Path) -> None:
    data = tmp_path / "data"
    daemon = start_daemon(data, "--rig", "sim")
    try:
        with daemon.client() as client:
            assert wait_until(lambda: connected(client), 20)
        post = Post(daemon.base_url, daemon.auth)
        post.start()
        time.sleep(0.1)  # mid-creation: expansion and the one transaction take ~0.2 s here
        daemon.proc.send_signal(signal.SIGKILL)
        daemon.proc.wait(10)
        post.join(30)
    finally:
        daemon.stop()
    assert integrity(data / "cdmsense.sqlite3") == "ok"
    with running_daemon(data, "--rig", "sim") as again, again.client() as client:
        campaigns = client.get("/api/campaigns").json()
        assert len(campaigns) <= 1, campaigns
        trials = client.get("/api/trials", params={"limit": 2000}).json()
        trials = trials["trials"] if isinstance(trials, dict) else trials
        if campaigns:  # the transaction committed before the kill: all of it
            assert campaigns[0]["progress"]["trials_total"] == 1000
            assert len(trials) == 1000
            assert {t["state"] for t in trials} <= {"interrupted"}, {t["state"] for t in trials}
        else:
            assert trials == []
        assert client.get("/api/health").status_code == 200
