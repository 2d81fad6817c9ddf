"""The history over REST: filters, notes and tags (guarded, validated, persisted), events, and
the daemon's ring of recent signals; the real app and services on the in-process twin."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from support.twin import SCALE, SMALL, running_app, twin_params, twin_rig

TOKEN = "history-api-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def settings_for(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                    web_dir=tmp_path / "web")


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    async with running_app(settings_for(tmp_path), twin_rig(SCALE, twin_params(5))) as daemon:
        yield daemon.client


async def run_trial(client: httpx.AsyncClient, section: int, label: str) -> int:
    answer = await client.post("/api/trials", json={"section": section, "label": label,
                                                    **SMALL}, headers=AUTH)
    assert answer.status_code == 201, answer.text
    trial_id: int = answer.json()["id"]
    # The poll shares the loop with the in-process twin: every 0.2 s, not 50 times a second,
    # and with room for a loaded machine (one trial once took over 60 s at a load of 15).
    async with asyncio.timeout(240):
        while (await client.get(f"/api/trials/{trial_id}")).json()["state"] != "completed":
            await asyncio.sleep(0.2)
    return trial_id


async def test_filter_annotate_and_read_the_events_of_old_trials(
        client: httpx.AsyncClient) -> None:
    first = await run_trial(client, 2, "Warm-up")
    second = await run_trial(client, 4, "paper s4")
    ids = lambda answer: [t["id"] for t in answer.json()]  # noqa: E731
    assert ids(await client.get("/api/trials", params={"section": 4})) == [second]
    assert ids(await client.get("/api/trials", params={"label": "WARM"})) == [first]
    assert ids(await client.get("/api/trials", params={"state": ["completed", "aborted"],
                                                       "order": "newest"})) == [second, first]
    assert ids(await client.get("/api/trials", params={"state": "aborted"})) == []
    url = f"/api/trials/{first}"
    edit = {"notes": "tendon B slack\nre-tensioned after", "tags": ["rig-2", " keep ", "rig-2"]}
    assert (await client.patch(url, json=edit)).status_code == 401
    assert (await client.patch(url, json=edit, headers={"Authorization": "Bearer no"})
            ).status_code == 403
    answer = await client.patch(url, json=edit, headers=AUTH)
    assert answer.status_code == 200, answer.text
    assert answer.json()["tags"] == ["rig-2", "keep"]  # trimmed, each once
    shown = (await client.get(url)).json()
    assert shown["notes"] == edit["notes"] and shown["tags"] == ["rig-2", "keep"]
    assert shown["progress"] == {"done": 41, "total": 41}  # the data are untouched
    assert ids(await client.get("/api/trials", params={"tag": "keep"})) == [first]
    events = (await client.get(f"{url}/events")).json()
    kinds = [(e["kind"], e["detail"].split(":")[0]) for e in events]
    assert kinds[0] == ("created", "queued") and ("state", "running") in kinds
    assert ("state", "completed") in kinds and kinds[-1] == ("annotated", "notes; tags rig-2, keep")


@pytest.mark.parametrize("body", [
    {"tags": ["a,b"]}, {"tags": [""]}, {"tags": ["x" * 41]}, {"tags": [f"t{i}" for i in range(21)]},
    {"notes": "n" * 10_001}, {"notes": 5}, {"colour": "red"}, {"tags": "one"},
])
async def test_bad_annotations_are_422_and_change_nothing(
        client: httpx.AsyncClient, body: dict[str, Any]) -> None:
    trial_id = (await client.post("/api/trials", json={"section": 1, **SMALL},
                                  headers=AUTH)).json()["id"]
    answer = await client.patch(f"/api/trials/{trial_id}", json=body, headers=AUTH)
    assert answer.status_code == 422, answer.text
    shown = (await client.get(f"/api/trials/{trial_id}")).json()
    assert shown["notes"] == "" and shown["tags"] == []


async def test_missing_ones_are_404_and_bad_filters_422(client: httpx.AsyncClient) -> None:
    assert (await client.patch("/api/trials/999", json={"notes": "x"}, headers=AUTH)
            ).status_code == 404
    assert (await client.get("/api/trials/999/events")).status_code == 404
    assert (await client.patch("/api/campaigns/999", json={"notes": "x"}, headers=AUTH)
            ).status_code == 404
    for params in ({"state": "sleeping"}, {"section": 6}, {"order": "random"},
                   {"label": "x" * 201}):
        assert (await client.get("/api/trials", params=params)).status_code == 422, params


async def test_campaign_notes_tags_events_and_filters(client: httpx.AsyncClient) -> None:
    body = {"label": "night run", "sections": [1], "repeats": 1, "notes": "from the form",
            **SMALL}
    created = (await client.post("/api/campaigns", json=body, headers=AUTH)).json()
    url = f"/api/campaigns/{created['id']}"
    # The notes typed in the campaign form are the campaign's notes in the history.
    assert created["notes"] == "from the form"
    assert (await client.get(url)).json()["notes"] == "from the form"
    answer = await client.patch(url, json={"tags": ["night"], "notes": "lights off"},
                                headers=AUTH)
    assert answer.status_code == 200 and answer.json()["notes"] == "lights off"
    listed = (await client.get("/api/campaigns", params={"tag": "night"})).json()
    assert [c["id"] for c in listed] == [created["id"]] and listed[0]["tags"] == ["night"]
    assert (await client.get("/api/campaigns", params={"label": "day"})).json() == []
    kinds = [e["kind"] for e in (await client.get(f"{url}/events")).json()]
    assert kinds[0] == "created" and "annotated" in kinds


async def test_the_daemon_keeps_the_recent_signals(client: httpx.AsyncClient) -> None:
    async with asyncio.timeout(30):
        while (page := (await client.get("/api/signals")).json())["samples"] < 50:
            await asyncio.sleep(0.05)
    assert page["capacity"] >= 10 * 60 * 200
    assert set(page["signals"]) == {"rl", "rr", "el_mm", "er_mm", "ma", "mb"}
    assert page["signals"]["el_mm"]["unit"] == "mm" and page["signals"]["ma"]["unit"] == "steps"
    assert page["t"] == sorted(page["t"]) and page["newest_s"] <= page["end_s"]
    assert all(0 <= v <= 1440 for v in page["signals"]["ma"]["low"])
    assert all(0 < v < 1024 for v in page["signals"]["rl"]["low"])
    small = (await client.get("/api/signals", params={"signals": "rl,ma", "max_points": 10}
                              )).json()
    assert set(small["signals"]) == {"rl", "ma"} and len(small["t"]) <= 10
    assert not small["raw"] and small["signals"]["rl"]["high"] is not None
    past = (await client.get("/api/signals", params={"end_s": page["oldest_s"] - 1})).json()
    assert past["samples"] == 0 and past["t"] == []
    for params in ({"signals": "rl,volts"}, {"signals": ""}, {"window_s": 0},
                   {"max_points": 0}, {"end_s": "soon"}):
        assert (await client.get("/api/signals", params=params)).status_code == 422, params
