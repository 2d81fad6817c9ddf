"""The latched e-stop (DESIGN §7, ISO 13850 semantics) over the real app, on the twin, sped up.

The app is the real one (``create_app``) with its lifespan running; the twin sits behind the
in-process port on a ``MonotonicClock(100)``, so the "no motion for 10 s" checks watch 10 s of
twin time in a tenth of a real second. ``tests/firmware/test_estop_through_daemon_on_sil.py``
does the same through the real firmware under simavr, in real time.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from cdmsense import protocol
from cdmsense.clock import MonotonicClock
from cdmsense.config import Settings
from cdmsense.rig.link import RigLink
from cdmsense.service import Services
from cdmsense.sim.firmware import TwinFirmware
from cdmsense.sim.world import TwinWorld
from cdmsense.trials import TrialManager
from support.twin import SCALE, SMALL, running_app, twin_params, twin_rig

TOKEN = "estop-test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
LONG = {**SMALL, "max_steps": 600}  # 121 rows: long enough to be mid-trial when stopped


@dataclass
class Rig:
    client: httpx.AsyncClient
    world: TwinWorld
    firmware: TwinFirmware
    clock: MonotonicClock
    link: RigLink
    manager: TrialManager
    services: Services


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    twin = twin_rig(SCALE, twin_params(11))
    async with running_app(settings, twin) as daemon:
        s = daemon.services
        yield Rig(daemon.client, twin.world, twin.firmware, twin.clock, s.rig, s.trials, s)


async def trial(r: Rig, trial_id: int) -> dict[str, Any]:
    body: dict[str, Any] = (await r.client.get(f"/api/trials/{trial_id}")).json()
    return body


async def wait_for(r: Rig, trial_id: int, predicate: Any, timeout_s: float = 30.0
                   ) -> dict[str, Any]:
    async with asyncio.timeout(timeout_s):
        while True:
            body = await trial(r, trial_id)
            if predicate(body):
                return body
            await asyncio.sleep(0.005)


async def assert_still_for(r: Rig, twin_s: float) -> tuple[int, int]:
    """The twin's actuators do not move for ``twin_s`` seconds of twin time (checked 40 times)."""
    start = r.world.actuator_steps()
    end_at = r.clock.now() + twin_s
    while r.clock.now() < end_at:
        assert r.world.actuator_steps() == start, "an actuator moved"
        assert not r.world.actuators_moving
        await r.clock.sleep(twin_s / 40)
    assert r.world.actuator_steps() == start
    return start


async def queue_three(r: Rig) -> list[int]:
    ids = []
    for section in (1, 2, 3):
        answer = await r.client.post("/api/trials", json={"section": section, **LONG},
                                     headers=AUTH)
        assert answer.status_code == 201, answer.text
        ids.append(answer.json()["id"])
    return ids


async def test_stop_needs_no_token_and_latches(rig: Rig) -> None:
    assert (await rig.client.post("/api/rig/move", json={"actuator": "A", "target": 600})
            ).status_code == 401  # everything else still needs it
    moving = await rig.client.post("/api/rig/move", json={"actuator": "A", "target": 600},
                                   headers=AUTH)
    assert moving.status_code == 200, moving.text
    stopped = await rig.client.post("/api/rig/stop")  # no token at all
    assert stopped.status_code == 200, stopped.text
    assert stopped.json()["estop"]["state"] == "estopped"
    estop = (await rig.client.get("/api/status")).json()["estop"]
    assert estop["state"] == "estopped" and estop["source"] == "rest"
    assert estop["by"].startswith("127.0.0.1") and estop["at"] > 0
    await assert_still_for(rig, 3.0)


@pytest.mark.parametrize("body", [
    {"content": b"{bad", "headers": {"content-type": "application/json"}},
    {"content": b"x", "headers": {"content-type": "text/plain"}},
    {"json": {"via": "elsewhere", "extra": 1}},
    {"json": {"via": "a" * 100_000}},  # over any JSON body limit
    {"content": b"[" * 5000, "headers": {"content-type": "application/json"}},
], ids=["not-json", "text", "other-schema", "oversized", "deep"])
async def test_no_body_can_keep_the_estop_from_latching(rig: Rig, body: dict[str, Any]) -> None:
    # The e-stop overrides everything: its optional body is a note, never a reason to refuse.
    stopped = await rig.client.post("/api/rig/stop", **body)
    assert stopped.status_code == 200, stopped.text
    assert "body was ignored" in stopped.json()["detail"]
    assert (await rig.client.get("/api/status")).json()["estop"]["state"] == "estopped"


async def test_estop_in_trial_1_of_3_holds_2_and_3_and_nothing_moves_until_a_start(
        rig: Rig) -> None:
    first, second, third = await queue_three(rig)
    await wait_for(rig, first, lambda t: t["progress"]["done"] >= 5)
    assert (await rig.client.post("/api/rig/stop")).status_code == 200
    ended = await wait_for(rig, first, lambda t: t["state"] not in ("running", "paused"))
    assert ended["state"] == "aborted" and ended["reason"].startswith("e-stop"), ended
    # Ten seconds of twin time: no motion at all, no homing, trials 2 and 3 held.
    stopped_at = await assert_still_for(rig, 10.0)
    assert stopped_at != (0, 0), "the e-stop must leave the actuators where they stopped"
    for held in (second, third):
        body = await trial(rig, held)
        assert body["state"] == "paused" and "e-stop" in body["reason"], body
    # Reset: clears the latch, moves nothing; the held trials stay held.
    refused = await rig.client.post("/api/rig/reset")
    assert refused.status_code == 401  # the reset needs the token
    reset = await rig.client.post("/api/rig/reset", headers=AUTH)
    assert reset.status_code == 200, reset.text
    assert reset.json()["estop"]["state"] == "ready"
    assert await assert_still_for(rig, 10.0) == stopped_at
    assert [(await trial(rig, t))["state"] for t in (second, third)] == ["paused", "paused"]
    # An explicit start: trial 2 runs (and moves); trial 3 stays held.
    resumed = await rig.client.post(f"/api/trials/{second}/resume", headers=AUTH)
    assert resumed.status_code == 200, resumed.text
    done = await wait_for(rig, second, lambda t: t["state"] in ("completed", "failed",
                                                                "aborted"))
    assert done["state"] == "completed", done
    assert (await trial(rig, third))["state"] == "paused"


async def test_while_latched_every_motion_command_is_refused_naming_the_latch(
        rig: Rig) -> None:
    first, second, _ = await queue_three(rig)
    await wait_for(rig, first, lambda t: t["progress"]["done"] >= 3)
    assert (await rig.client.post("/api/rig/stop")).status_code == 200
    await wait_for(rig, first, lambda t: t["state"] == "aborted")
    before = rig.world.actuator_steps()
    refused = {
        "MOVE": await rig.client.post("/api/rig/move", json={"actuator": "A", "target": 0},
                                      headers=AUTH),
        "SLIDE": await rig.client.post("/api/rig/slide", json={"side": "B", "target": 0},
                                       headers=AUTH),
        "HOME": await rig.client.post("/api/rig/home", json={"side": "B"}, headers=AUTH),
        "ZERO": await rig.client.post("/api/rig/zero", headers=AUTH),
        "trial start": await rig.client.post("/api/trials", json={"section": 1, **SMALL},
                                             headers=AUTH),
        "trial resume": await rig.client.post(f"/api/trials/{second}/resume", headers=AUTH),
        "campaign start": await rig.client.post("/api/campaigns", json={
            "sections": [1], "repeats": 1, **SMALL}, headers=AUTH),
    }
    for what, answer in refused.items():
        assert answer.status_code == 409, (what, answer.text)
        assert "e-stop" in answer.json()["detail"] and "reset" in answer.json()["detail"], what
    # Not even the link below the API sends motion while latched.
    with pytest.raises(Exception, match="e-stop"):
        await rig.link.move("A", 0)
    await assert_still_for(rig, 2.0)
    assert rig.world.actuator_steps() == before
    # STOP itself stays accepted (and is acknowledged by the rig) while latched.
    assert (await rig.client.post("/api/rig/stop")).status_code == 200


async def test_the_latch_is_in_status_events_and_metrics(rig: Rig) -> None:
    with rig.services.hub.subscribe(64) as events:
        stopped = await rig.client.post("/api/rig/stop", json={"via": "dashboard-button"})
        assert stopped.status_code == 200, stopped.text
        metrics = (await rig.client.get("/metrics")).text
        assert "cdmsense_estop_latched 1.0" in metrics
        assert 'cdmsense_estop_engaged_total{source="dashboard"} 1.0' in metrics
        status = (await rig.client.get("/api/status")).json()["estop"]
        assert status["source"] == "dashboard" and status["via"] == "dashboard-button"
        assert (await rig.client.post("/api/rig/reset", headers=AUTH)).status_code == 200
        seen = []
        async with asyncio.timeout(5):
            while len(seen) < 2:
                event = await events.get()
                if event["topic"] == "estop":
                    seen.append(event)
    assert [e["event"] for e in seen] == ["engaged", "reset"]
    assert seen[0]["state"] == "estopped" and seen[1]["state"] == "ready"
    assert "cdmsense_estop_latched 0.0" in (await rig.client.get("/metrics")).text
    assert 'cdmsense_estop_resets_total 1.0' in (await rig.client.get("/metrics")).text


async def test_a_firmware_estop_latches_the_daemon_too(rig: Rig) -> None:
    # A STOP that reaches the firmware some other way (a second host, the rig's own button)
    # comes back as EVT ESTOP and the e-stop flag in the samples: the daemon latches.
    # Written to the firmware as another host would, not through the daemon's link: a STOP the
    # daemon sends is its own e-stop's, and the rig's answer to it latches nothing new.
    rig.firmware.receive(protocol.encode(protocol.Stop(990_001)))
    async with asyncio.timeout(5):
        while (await rig.client.get("/api/status")).json()["estop"]["state"] != "estopped":
            await asyncio.sleep(0.01)
    estop = (await rig.client.get("/api/status")).json()["estop"]
    assert estop["source"] == "firmware" and "ESTOP" in estop["detail"]
    answer = await rig.client.post("/api/rig/move", json={"actuator": "A", "target": 10},
                                   headers=AUTH)
    assert answer.status_code == 409


async def test_zero_rate_slide_move_and_calibration_are_refused_while_a_trial_runs(
        rig: Rig) -> None:
    created = (await rig.client.post("/api/trials", json={"section": 1, **LONG},
                                     headers=AUTH)).json()
    await wait_for(rig, created["id"], lambda t: t["progress"]["done"] >= 2)
    refused = {
        "ZERO": await rig.client.post("/api/rig/zero", headers=AUTH),
        "RATE": await rig.client.post("/api/rig/rate", json={"hz": 50}, headers=AUTH),
        "SLIDE": await rig.client.post("/api/rig/slide", json={"side": "B", "target": 0},
                                       headers=AUTH),
        "HOME": await rig.client.post("/api/rig/home", json={"side": "L"}, headers=AUTH),
        "MOVE": await rig.client.post("/api/rig/move", json={"actuator": "B", "target": 5},
                                      headers=AUTH),
        "calibration": await rig.client.post("/api/calibration/camera/capture", json={
            "views": 3, "square_mm": 25, "interval_s": 0}, headers=AUTH),
    }
    for what, answer in refused.items():
        assert answer.status_code == 409, (what, answer.text)
        assert f"trial {created['id']}" in answer.json()["detail"], (what, answer.text)
    assert min(rig.world.encoder_counts()) > 100  # at section 1 (884 counts): not zeroed
    assert rig.firmware.rate_hz == 20
    done = await wait_for(rig, created["id"], lambda t: t["state"] != "running")
    assert done["state"] == "completed", done
    assert (await rig.client.post("/api/rig/rate", json={"hz": 20}, headers=AUTH)
            ).status_code == 200


async def test_no_manual_move_slips_in_while_a_campaign_owns_the_rig(rig: Rig) -> None:
    # Issue 12, item 12: a manual MOVE was accepted between a campaign's trials, or between
    # its submission and its first trial. Record, for every MOVE that reaches the link, whether
    # a campaign was unfinished at that instant; tag the manual ones by their timeout.
    manual_timeout = 7.25
    slipped: list[str] = []
    real_move = rig.link.move

    async def recording_move(actuator: Any, target: int, *, wait: bool = True,
                             timeout_s: float = 30.0) -> None:
        if timeout_s == manual_timeout:
            live = [c for c in rig.manager.campaigns() if c.state in ("queued", "running")]
            if live:
                slipped.append(f"MOVE {actuator} {target} while campaign {live[0].id} "
                               f"was {live[0].state}")
        await real_move(actuator, target, wait=wait, timeout_s=timeout_s)

    rig.link.move = recording_move  # type: ignore[method-assign]
    body = {"sections": [1, 2], "repeats": 1, **SMALL, "max_steps": 20}
    move = {"actuator": "B", "target": 0, "timeout_s": manual_timeout}

    async def hammer(stop: asyncio.Event) -> int:
        accepted = 0
        while not stop.is_set():
            answer = await rig.client.post("/api/rig/move", json=move, headers=AUTH)
            accepted += answer.status_code in (200, 202)
            await asyncio.sleep(0)
        return accepted

    for _ in range(3):
        stop = asyncio.Event()
        hammering = asyncio.create_task(hammer(stop))
        await asyncio.sleep(0)
        created = await rig.client.post("/api/campaigns", json=body, headers=AUTH)
        assert created.status_code == 201, created.text
        await rig.manager.wait_campaign(created.json()["id"], timeout_s=30)
        stop.set()
        await hammering
    assert slipped == []


async def test_an_estop_holds_the_campaign_which_reruns_the_stopped_trial_when_resumed(
        rig: Rig) -> None:
    body = {"sections": [1, 2], "repeats": 1, **SMALL}
    campaign = (await rig.client.post("/api/campaigns", json=body, headers=AUTH)).json()
    url = f"/api/campaigns/{campaign['id']}"
    first = campaign["trials"][0]["id"]
    await wait_for(rig, first, lambda t: t["progress"]["done"] >= 4)
    assert (await rig.client.post("/api/rig/stop")).status_code == 200
    await wait_for(rig, first, lambda t: t["state"] == "aborted")
    held = (await rig.client.get(url)).json()
    assert held["state"] == "paused" and "e-stop" in held["reason"], held
    states = [(t["id"], t["state"]) for t in held["trials"]]
    assert states[0] == (first, "aborted") and [s for _, s in states[1:]] == ["queued"] * 2
    assert "re-run of trial" in held["trials"][1]["label"]
    assert held["progress"]["trials_total"] == 2  # the re-run takes the stopped trial's place
    assert (await rig.client.post(f"{url}/resume", headers=AUTH)).status_code == 409
    assert (await rig.client.post("/api/rig/reset", headers=AUTH)).status_code == 200
    await assert_still_for(rig, 5.0)
    assert (await rig.client.get(url)).json()["state"] == "paused"
    assert (await rig.client.post(f"{url}/resume", headers=AUTH)).status_code == 200
    done = await rig.manager.wait_campaign(campaign["id"], timeout_s=30)
    assert done.state == "completed", done.reason
    final = (await rig.client.get(url)).json()
    assert final["progress"]["trials_done"] == 2 and final["progress"]["trials_total"] == 2
    assert final["progress"]["done"] == final["progress"]["total"] == 82
    assert [t["section"] for t in final["trials"] if t["state"] == "completed"] == [1, 2]


async def test_start_trial_says_it_queues_and_queued_trials_can_be_removed(rig: Rig) -> None:
    running = (await rig.client.post("/api/trials", json={"section": 1, **LONG},
                                     headers=AUTH)).json()
    await wait_for(rig, running["id"], lambda t: t["state"] == "running")
    second = (await rig.client.post("/api/trials", json={"section": 4, **SMALL,
                                                         "label": "next"}, headers=AUTH)).json()
    third = (await rig.client.post("/api/trials", json={"section": 5, **SMALL},
                                   headers=AUTH)).json()
    assert second["state"] == "queued"
    assert second["queue"]["position"] == 1 and second["queue"]["running"] == running["id"]
    assert f"behind trial {running['id']} (running)" in second["queue"]["waiting_for"]
    assert third["queue"]["position"] == 2
    queue = (await rig.client.get("/api/trials/queue")).json()
    assert [q["id"] for q in queue] == [second["id"], third["id"]]
    assert queue[0]["section"] == 4 and queue[0]["label"] == "next" and queue[0]["removable"]
    assert queue[0]["spec"]["max_steps"] == SMALL["max_steps"]
    removed = await rig.client.post(f"/api/trials/{second['id']}/abort", headers=AUTH)
    assert removed.json()["state"] == "aborted"
    assert removed.json()["reason"] == "removed from the queue by request"
    assert [q["id"] for q in (await rig.client.get("/api/trials/queue")).json()] == [third["id"]]
    await rig.client.post(f"/api/trials/{running['id']}/abort", headers=AUTH)
    done = await wait_for(rig, third["id"], lambda t: t["state"] in ("completed", "failed"))
    assert done["state"] == "completed"
    assert (await rig.client.get("/api/trials/queue")).json() == []
