"""A lab of three rigs on one real nats-server, run from the hub's API, as a lab would.

Three ``cdmsense serve --rig sim --nats … --rig-id …`` daemons and one ``cdmsense hub``, all
real processes on real sockets. The hub sees them all; it starts a campaign on one and e-stops
another; the campaign's archive lands in the object store and is byte for byte the rig's own
download; a stand-alone trial's archive holds its REST CSVs byte for byte; the shape comes at
the reduced rate; every command answers as REST answers it, errors included.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from support.daemon import DaemonProcess, wait_until
from support.lab import (
    LONGER,
    TINY,
    hub_rig,
    object_bytes,
    objects,
    start_hub,
    start_rig,
    stream_events,
)
from support.nats_server import NatsServer, running_nats

pytestmark = pytest.mark.slow

RIGS = ("rig-a", "rig-b", "rig-c")


@dataclass
class Lab:
    nats: NatsServer
    rigs: dict[str, DaemonProcess]
    hub: DaemonProcess

    def rest(self, rig: str) -> httpx.Client:
        return self.rigs[rig].client()

    def hub_client(self) -> httpx.Client:
        return httpx.Client(base_url=self.hub.base_url, timeout=20.0,
                            headers={"Authorization": f"Bearer {self.hub.token}"})


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    root = tmp_path_factory.mktemp("lab")
    with running_nats(root / "nats") as server:
        hub = start_hub(root / "hub", server.url)
        rigs: dict[str, DaemonProcess] = {}
        try:
            for rig in RIGS:
                rigs[rig] = start_rig(root / rig, server.url, rig)
            yield Lab(server, rigs, hub)
        finally:
            for daemon in rigs.values():
                daemon.stop()
            hub.stop()


def test_the_hub_lists_every_rig_live_with_its_state(lab: Lab) -> None:
    with lab.hub_client() as hub:
        assert wait_until(lambda: {r["rig"]: r["presence"] for r in hub.get("/api/rigs").json()}
                          == dict.fromkeys(RIGS, "live"), 30, 0.2), hub.get("/api/rigs").text
        for rig in RIGS:
            assert wait_until(lambda rig=rig: (hub_rig(hub, rig) or {}).get("state") == "idle",
                              20, 0.2), hub_rig(hub, rig)
            item = hub_rig(hub, rig)
            assert item is not None and item["link"]["connected"] is True
            assert item["estop"]["latched"] is False
        page = hub.get("/")
        assert page.status_code == 200 and "Rigs" in page.text


def test_a_campaign_started_from_the_hub_runs_and_its_archive_is_the_rigs_own_download(
        lab: Lab, tmp_path: Path) -> None:
    with lab.hub_client() as hub, lab.rest("rig-a") as rest:
        started = hub.post("/api/rigs/rig-a/campaigns", json=TINY)
        assert started.status_code == 201, started.text
        cid = started.json()["id"]
        # The rig's own REST API knows it: the hub went through its trial manager.
        assert rest.get(f"/api/campaigns/{cid}").json()["label"] == "tiny"
        assert wait_until(lambda: rest.get(f"/api/campaigns/{cid}").json()["state"]
                          == "completed", 60, 0.2)
        # The hub shows the progress to the end, and the archive in the object store.
        assert wait_until(lambda: ((hub_rig(hub, "rig-a") or {}).get("campaign") or {}).get(
            "state") == "completed", 20, 0.2)
        rig_a = hub_rig(hub, "rig-a")
        assert rig_a is not None and rig_a["campaign"]["progress"]["done"] == 5

        def listed() -> list[dict[str, object]]:
            return [a for a in hub.get("/api/archives").json()
                    if a["rig"] == "rig-a" and a["kind"] == "campaign" and a["id"] == cid]

        assert wait_until(lambda: len(listed()) == 1, 30, 0.2), hub.get("/api/archives").text
        entry = listed()[0]
        assert entry["state"] == "completed" and entry["rows"] == 5
        from_hub = hub.get(f"/api/archives/{entry['name']}")
        assert from_hub.status_code == 200
        own = rest.get(f"/api/campaigns/{cid}/archive")
        assert own.status_code == 200
        assert from_hub.content == own.content  # byte for byte
        assert object_bytes(lab.nats.url, str(entry["name"])) == own.content
        with zipfile.ZipFile(io.BytesIO(own.content)) as zf:
            names = zf.namelist()
            manifest = json.loads(zf.read("manifest.json"))
            assert any(n.startswith("mcap/") for n in names), names
            for path, digest in manifest["sha256"].items():
                assert hashlib.sha256(zf.read(path)).hexdigest() == digest
        # One object for the dataset, however often its rig checks.
        names_now = [n for n in objects(lab.nats.url) if n.startswith("rig-a/campaign-")]
        assert names_now.count(str(entry["name"])) == 1


def test_the_hub_estops_one_rig_and_leaves_the_others_running(lab: Lab) -> None:
    with lab.hub_client() as hub, lab.rest("rig-b") as rest_b, lab.rest("rig-c") as rest_c:
        running_b = hub.post("/api/rigs/rig-b/campaigns", json=LONGER)
        running_c = hub.post("/api/rigs/rig-c/campaigns", json=LONGER)
        assert running_b.status_code == running_c.status_code == 201
        first_b = running_b.json()["trials"][0]["id"]
        cid_c = running_c.json()["id"]
        assert wait_until(lambda: rest_b.get(f"/api/trials/{first_b}").json()["progress"]["done"]
                          >= 3, 60, 0.1)
        stop = httpx.post(f"{lab.hub.base_url}/api/rigs/rig-b/stop", timeout=10)  # no token
        assert stop.status_code == 200, stop.text
        assert stop.json()["estop"]["latched"] is True
        status = rest_b.get("/api/status").json()["estop"]
        assert status["latched"] is True and status["source"] == "nats"
        assert wait_until(lambda: rest_b.get(f"/api/trials/{first_b}").json()["state"]
                          == "aborted", 20, 0.1)
        # While latched the rig refuses to start anything, over NATS as over REST, same words.
        over_nats = hub.post("/api/rigs/rig-b/campaigns", json=TINY)
        over_rest = rest_b.post("/api/campaigns", json=TINY, headers=lab.rigs["rig-b"].auth)
        assert over_nats.status_code == over_rest.status_code == 409
        assert over_nats.json()["detail"] == over_rest.json()["detail"]
        assert wait_until(lambda: (hub_rig(hub, "rig-b") or {}).get("state") == "estopped",
                          10, 0.1)
        # The other rig never noticed.
        assert rest_c.get("/api/status").json()["estop"]["latched"] is False
        assert wait_until(lambda: rest_c.get(f"/api/campaigns/{cid_c}").json()["state"]
                          == "completed", 90, 0.2)
        # Reset from the hub (operator): moves nothing, the held campaign stays held.
        reset = hub.post("/api/rigs/rig-b/cmd/reset", json={})
        assert reset.status_code == 200 and reset.json()["estop"]["latched"] is False
        assert rest_b.get(f"/api/campaigns/{running_b.json()['id']}").json()["state"] == "paused"


def test_commands_answer_as_rest_does_errors_included(lab: Lab) -> None:
    """The same call over REST and over NATS (through the hub): same status, same detail."""
    daemon = lab.rigs["rig-a"]
    cases = [
        ("trial_pause", {"id": 999}, "POST", "/api/trials/999/pause", None),
        ("trial_abort", {"id": 999}, "POST", "/api/trials/999/abort", None),
        ("campaign_resume", {"id": 999}, "POST", "/api/campaigns/999/resume", None),
        ("campaign_start", {"sections": [9], "max_steps": 15}, "POST", "/api/campaigns",
         {"sections": [9], "max_steps": 15}),
        ("trial_start", {"section": 1, "direction": "sideways"}, "POST", "/api/trials",
         {"section": 1, "direction": "sideways"}),
        ("trial_start", {"section": 1, "bogus": 1}, "POST", "/api/trials",
         {"section": 1, "bogus": 1}),
        ("campaign_resume", {"id": 1}, "POST", "/api/campaigns/1/resume", None),  # completed
    ]
    with lab.hub_client() as hub, daemon.client() as rest:
        for verb, body, method, path, rest_body in cases:
            over_nats = hub.post(f"/api/rigs/rig-a/cmd/{verb}", json=body)
            over_rest = rest.request(method, path, json=rest_body, headers=daemon.auth)
            assert over_nats.status_code == over_rest.status_code, (verb, over_nats.text,
                                                                    over_rest.text)
            assert over_nats.status_code in (404, 409, 422), over_nats.text
            assert over_nats.json()["detail"] == over_rest.json()["detail"], verb
        # A body that is not even an id, a verb that does not exist, a rig that does not exist.
        assert hub.post("/api/rigs/rig-a/cmd/trial_pause", json={"id": "x"}).status_code == 422
        assert hub.post("/api/rigs/rig-a/cmd/selfdestruct", json={}).status_code == 404
        nobody = hub.post("/api/rigs/rig-z/cmd/status", json={})
        assert nobody.status_code == 503 and "rig-z" in nobody.json()["detail"]
        # The hub's own access rules: its token for state changes (STOP aside).
        before = len(rest.get("/api/campaigns").json())
        bare = httpx.post(f"{lab.hub.base_url}/api/rigs/rig-a/campaigns", json=TINY, timeout=10)
        assert bare.status_code == 401
        assert len(rest.get("/api/campaigns").json()) == before


def test_events_reach_the_stream_once_each_in_order(lab: Lab) -> None:
    events = stream_events(lab.nats.url)
    assert events, "no events in the stream"
    seen: dict[tuple[str, str], list[int]] = {}
    for event in events:
        seen.setdefault((event["rig"], event["boot"]), []).append(event["seq"])
    for key, seqs in seen.items():
        assert seqs == sorted(set(seqs)), key  # each once, in order
    topics = {e["topic"] for e in events}
    assert {"trial.state", "campaign.state", "trial.progress", "estop"} <= topics
    assert "trial.row" not in topics  # rows travel in the archives
    with lab.hub_client() as hub:
        stats = hub.get("/api/stats").json()
        assert stats["events"] >= len(events) - 5
        assert stats["event_latency_ms"]["p99"] is not None


def test_a_stand_alone_trial_lands_in_the_object_store_as_its_rest_csvs(lab: Lab) -> None:
    spec = {k: v for k, v in TINY.items() if k not in ("sections", "repeats")}
    with lab.hub_client() as hub, lab.rest("rig-a") as rest:
        created = rest.post("/api/trials", json={**spec, "section": 2}, headers=lab.rigs[
            "rig-a"].auth)
        assert created.status_code == 201, created.text
        tid = created.json()["id"]
        assert wait_until(lambda: rest.get(f"/api/trials/{tid}").json()["state"]
                          == "completed", 60, 0.2)

        def listed() -> list[dict[str, object]]:
            return [a for a in hub.get("/api/archives").json()
                    if a["rig"] == "rig-a" and a["kind"] == "trial" and a["id"] == tid]

        assert wait_until(lambda: len(listed()) == 1, 30, 0.2), hub.get("/api/archives").text
        name = str(listed()[0]["name"])
        assert name.startswith(f"rig-a/trial-{tid:06d}-")
        blob = hub.get(f"/api/archives/{name}")
        assert blob.status_code == 200 and blob.content == object_bytes(lab.nats.url, name)
        with zipfile.ZipFile(io.BytesIO(blob.content)) as zf:
            manifest = json.loads(zf.read("manifest.json"))
            assert manifest["format"] == "cdmsense-trial-archive/1"
            (entry,) = manifest["trials"]
            assert entry["id"] == tid and entry["state"] == "completed" and entry["rows"] == 5
            for path, digest in manifest["sha256"].items():
                assert hashlib.sha256(zf.read(path)).hexdigest() == digest
            # Its CSVs are the rig's own downloads, byte for byte.
            for layout in ("paper", "full"):
                own = rest.get(f"/api/trials/{tid}/csv", params={"layout": layout})
                assert zf.read(entry["files"][layout]["path"]) == own.content, layout


async def _shape_frames(url: str, rig: str, seconds: float) -> list[dict[str, object]]:
    import asyncio

    import nats

    nc = await nats.connect(url)
    frames: list[dict[str, object]] = []
    try:
        sub = await nc.subscribe(f"cdm.{rig}.shape")
        deadline = asyncio.get_running_loop().time() + seconds
        while (left := deadline - asyncio.get_running_loop().time()) > 0:
            try:
                msg = await sub.next_msg(timeout=left)
            except Exception:  # nats' TimeoutError: the window is over
                break
            frames.append(json.loads(msg.data))
        return frames
    finally:
        await nc.close()


def test_the_shape_reaches_the_lab_at_the_reduced_rate(lab: Lab) -> None:
    import asyncio

    # The rigs sample at 20 Hz; the feed sends the newest frame at --nats-shape-hz (2 Hz by
    # default): a 4 s window holds a few frames, not the 80 a full-rate feed would send.
    frames = asyncio.run(_shape_frames(lab.nats.url, "rig-a", 4.0))
    assert 2 <= len(frames) <= 2 * 4 + 2, len(frames)
    assert all(f["type"] == "shape" and "joints" in f and "sample" in f for f in frames)
    seqs = [int(str(f["seq"])) for f in frames]
    assert seqs == sorted(seqs) and min(b - a for a, b in itertools.pairwise(seqs)) >= 2, seqs


def test_a_rig_that_stops_cleanly_leaves_the_bucket_at_once(lab: Lab) -> None:
    lab.rigs["rig-c"].stop()
    with lab.hub_client() as hub:
        assert wait_until(lambda: (hub_rig(hub, "rig-c") or {}).get("presence") == "stopped",
                          10, 0.1), hub_rig(hub, "rig-c")
        assert (hub_rig(hub, "rig-a") or {}).get("presence") == "live"
