"""The lab's faults, for real: a nats-server that is not there, one killed mid-trial and
started again, a rig killed with SIGKILL.

- NATS down at start: the daemon runs (a whole campaign) without it, says so once, and
  publishes what happened meanwhile when the server comes.
- NATS lost mid-trial: the trial goes on; the link is logged lost once and back once; the
  events and the archive arrive afterwards, each exactly once, none missing.
- A rig killed: it turns dead on the hub and leaves the bucket after its TTL; restarted, it is
  live again and its interrupted trial (and the campaign's archive) shows on the hub.
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import DaemonProcess, wait_until
from support.lab import (
    HUB_TOKEN,
    LONGER,
    TINY,
    hub_rig,
    object_bytes,
    objects,
    rig_beat,
    start_hub,
    start_rig,
    stream_events,
)
from support.nats_server import NatsServer, free_port, running_nats

pytestmark = pytest.mark.slow


def campaign_state(client: httpx.Client, cid: int) -> str:
    return str(client.get(f"/api/campaigns/{cid}").json()["state"])


def done_rows(client: httpx.Client, trial_id: int) -> int:
    return int(client.get(f"/api/trials/{trial_id}").json()["progress"]["done"])


def archive_names(url: str, rig: str, cid: int) -> list[str]:
    return [n for n in objects(url) if n.startswith(f"{rig}/campaign-{cid:06d}-")]


def assert_each_once(events: list[dict[str, Any]], rig: str) -> list[dict[str, Any]]:
    """The rig's events in the stream: per boot, sequence numbers 1..n, each once."""
    mine = [e for e in events if e["rig"] == rig]
    by_boot: dict[str, list[int]] = {}
    for event in mine:
        by_boot.setdefault(event["boot"], []).append(event["seq"])
    for boot, seqs in by_boot.items():
        assert seqs == list(range(1, len(seqs) + 1)), (boot, seqs)
    return mine


def count(log: str, text: str) -> int:
    return log.count(text)


def test_nats_down_at_start_the_daemon_runs_and_publishes_when_it_comes(tmp_path: Path) -> None:
    port = free_port()
    url = f"nats://127.0.0.1:{port}"
    daemon = start_rig(tmp_path / "rig", url, "rig-late")
    server = NatsServer(tmp_path / "nats", port)
    try:
        with daemon.client() as rest:
            assert wait_until(lambda: rest.get("/api/status").json()["rig"]["connected"], 20)
            created = rest.post("/api/campaigns", json=TINY, headers=daemon.auth)
            assert created.status_code == 201
            cid = created.json()["id"]
            assert wait_until(lambda: campaign_state(rest, cid) == "completed", 60, 0.2)
            assert count(daemon.log_text(), "unreachable") == 1, daemon.log_text()
            server.start()
            assert wait_until(lambda: archive_names(url, "rig-late", cid), 30, 0.3), \
                daemon.log_text()[-3000:]
            events = assert_each_once(stream_events(url), "rig-late")
            ends = [e for e in events if e["topic"] == "campaign.state"
                    and e["data"]["state"] == "completed"]
            assert len(ends) == 1
            log = daemon.log_text()
            assert count(log, "unreachable") == 1 and count(log, "NATS: connected") == 1, log
        # Restarted without its ledger (lost, say): it checks, finds the archive there with
        # the same SHA-256, and does not send it again.
        name = archive_names(url, "rig-late", cid)[0]
        nuid = objects(url)[name].nuid
        daemon.stop()
        (tmp_path / "rig" / "fleet" / "published.json").unlink()
        daemon = start_rig(tmp_path / "rig", url, "rig-late")
        assert wait_until(lambda: ((rig_beat(url, "rig-late") or {}).get("archives") or {}).get(
            "already_there") == 1, 30, 0.3), rig_beat(url, "rig-late")
        assert objects(url)[name].nuid == nuid and len(archive_names(url, "rig-late", cid)) == 1
    finally:
        daemon.stop()
        server.stop()


def test_nats_lost_mid_trial_the_trial_goes_on_and_nothing_is_lost_or_doubled(
        tmp_path: Path) -> None:
    with running_nats(tmp_path / "nats") as server:
        daemon = start_rig(tmp_path / "rig", server.url, "rig-x")
        hub = start_hub(tmp_path / "hub", server.url)
        try:
            with daemon.client() as rest, httpx.Client(base_url=hub.base_url,
                                                       timeout=10) as page:
                assert wait_until(lambda: "NATS: connected" in daemon.log_text(), 20)
                assert wait_until(lambda: rest.get("/api/status").json()["rig"]["connected"],
                                  20)
                created = rest.post("/api/campaigns", json=LONGER, headers=daemon.auth)
                cid = created.json()["id"]
                trial = created.json()["trials"][0]["id"]
                assert wait_until(lambda: done_rows(rest, trial) >= 3, 60, 0.1)
                server.kill()  # mid-trial
                at_loss = done_rows(rest, trial)
                assert wait_until(lambda: "link to" in daemon.log_text(), 10, 0.1)
                # The trial goes on without NATS.
                assert wait_until(lambda: done_rows(rest, trial) >= at_loss + 3, 30, 0.1)
                assert rest.get(f"/api/trials/{trial}").json()["state"] == "running"
                server.start()  # same port, same store
                assert wait_until(lambda: campaign_state(rest, cid) == "completed", 60, 0.2)
                assert wait_until(lambda: archive_names(server.url, "rig-x", cid), 30, 0.3), \
                    daemon.log_text()[-3000:]
                assert wait_until(lambda: any(
                    e["topic"] == "campaign.state" and e["data"]["state"] == "completed"
                    for e in stream_events(server.url)), 20, 0.3)
                events = assert_each_once(stream_events(server.url), "rig-x")
                # The hub came through the restart too: every event once, the end shown.
                assert wait_until(lambda: page.get("/api/stats").json()["events"]
                                  == len(events), 30, 0.2), (page.get("/api/stats").json(),
                                                             len(events))
                assert wait_until(lambda: ((hub_rig(page, "rig-x") or {}).get("campaign")
                                           or {}).get("state") == "completed", 10, 0.2)
            states = [(e["data"]["trial_id"], e["data"]["state"]) for e in events
                      if e["topic"] == "trial.state"]
            assert states.count((trial, "running")) == 1
            assert states.count((trial, "completed")) == 1
            assert len(archive_names(server.url, "rig-x", cid)) == 1
            log = daemon.log_text()
            assert count(log, "link to") == 1 and count(log, "link back") == 1, log
        finally:
            daemon.stop()
            hub.stop()


def test_a_killed_rig_turns_dead_leaves_the_bucket_and_returns_with_its_interrupted_trial(
        tmp_path: Path) -> None:
    with running_nats(tmp_path / "nats") as server:
        # This rig creates the bucket: a TTL of 3 s, so the test need not wait 15.
        data = tmp_path / "rig"
        daemon: DaemonProcess = start_rig(data, server.url, "rig-k", "--nats-rig-ttl-s", "3")
        hub = start_hub(tmp_path / "hub", server.url)
        again: DaemonProcess | None = None
        try:
            # The page waits idle while the campaign completes; a connection kept longer than
            # the hub's 5 s keep-alive can be closed by it just as a request goes out.
            with daemon.client() as rest, httpx.Client(
                    base_url=hub.base_url, timeout=10,
                    limits=httpx.Limits(keepalive_expiry=2.0)) as page:
                assert wait_until(lambda: (hub_rig(page, "rig-k") or {}).get("presence")
                                  == "live", 20, 0.1)
                assert wait_until(lambda: rest.get("/api/status").json()["rig"]["connected"],
                                  20)
                created = rest.post("/api/campaigns", json=LONGER, headers=daemon.auth)
                cid = created.json()["id"]
                trial = created.json()["trials"][0]["id"]
                assert wait_until(lambda: done_rows(rest, trial) >= 2, 60, 0.1)
                daemon.stop(signal.SIGKILL)
                assert wait_until(lambda: (hub_rig(page, "rig-k") or {}).get("presence")
                                  == "dead", 10, 0.1)
                # ... and out of the bucket once its TTL has passed.
                assert wait_until(lambda: (hub_rig(page, "rig-k") or {}).get("left") == "gone",
                                  15, 0.2), hub_rig(page, "rig-k")
                assert not archive_names(server.url, "rig-k", cid)  # it never finished
                again = start_rig(data, server.url, "rig-k", "--nats-rig-ttl-s", "3")
                assert wait_until(lambda: (hub_rig(page, "rig-k") or {}).get("presence")
                                  == "live", 20, 0.1)
                item = hub_rig(page, "rig-k")
                assert item is not None and trial in item["interrupted_at_start"]
                assert wait_until(lambda: any(
                    e["topic"] == "trial.state" and e["data"].get("trial_id") == trial
                    and e["data"]["state"] == "interrupted"
                    for e in (hub_rig(page, "rig-k") or {}).get("events", [])), 10, 0.1)
                assert wait_until(lambda: len(archive_names(server.url, "rig-k", cid)) == 1,
                                  30, 0.3)
                listed = [a for a in page.get("/api/archives").json()
                          if a["rig"] == "rig-k" and a["id"] == cid]
                assert listed and listed[0]["state"] == "interrupted"
                # Resumed from the hub, it completes; its object is replaced, not added to.
                resumed = page.post("/api/rigs/rig-k/cmd/campaign_resume", json={"id": cid},
                                    headers={"Authorization": f"Bearer {HUB_TOKEN}"})
                assert resumed.status_code == 200, resumed.text
                with again.client() as rest_again:
                    assert wait_until(lambda: campaign_state(rest_again, cid) == "completed",
                                      60, 0.2)

                    def completed_archive() -> bool:
                        found = [a for a in page.get("/api/archives").json()
                                 if a["rig"] == "rig-k" and a["id"] == cid]
                        return len(found) == 1 and found[0]["state"] == "completed"

                    assert wait_until(completed_archive, 30, 0.3)
                    own = rest_again.get(f"/api/campaigns/{cid}/archive").content
                assert archive_names(server.url, "rig-k", cid) == [listed[0]["name"]]
                assert object_bytes(server.url, str(listed[0]["name"])) == own
        finally:
            daemon.stop()
            if again is not None:
                again.stop()
            hub.stop()
