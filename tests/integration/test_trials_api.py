"""The trials and campaigns REST routes, on the app factory with the in-process twin.

The app is the real one (``create_app``) with its lifespan running; its services are composed
here the way the service layer does it, with the twin behind the in-process port, sped up.
"""

from __future__ import annotations

import asyncio
import csv
import io
import zipfile
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from support.twin import SCALE, SMALL, running_app, twin_params, twin_rig

TOKEN = "trials-api-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    async with running_app(settings, twin_rig(SCALE, twin_params(5))) as daemon:
        yield daemon.client


async def wait_state(client: httpx.AsyncClient, url: str, states: set[str],
                     timeout_s: float = 30.0) -> dict[str, Any]:
    async with asyncio.timeout(timeout_s):
        while True:
            body: dict[str, Any] = (await client.get(url)).json()
            if body["state"] in states:
                return body
            await asyncio.sleep(0.01)


async def test_create_run_and_export_a_trial(client: httpx.AsyncClient) -> None:
    answer = await client.post("/api/trials", json={"section": 2, **SMALL}, headers=AUTH)
    assert answer.status_code == 201, answer.text
    created = answer.json()
    assert created["state"] == "queued" and created["progress"] == {"done": 0, "total": 41}
    url = f"/api/trials/{created['id']}"
    done = await wait_state(client, url, {"completed", "failed", "aborted"})
    assert done["state"] == "completed" and done["progress"] == {"done": 41, "total": 41}
    listed = (await client.get("/api/trials")).json()
    assert [t["id"] for t in listed] == [created["id"]]
    rows = (await client.get(f"{url}/rows", params={"offset": 40})).json()
    assert rows["total"] == 41 and [r["index"] for r in rows["rows"]] == [40]
    assert rows["rows"][0]["joints_mm"] is None and rows["rows"][0]["commanded_steps"] == 0
    paper = await client.get(f"{url}/csv", params={"layout": "paper"})
    assert paper.status_code == 200 and paper.headers["content-type"].startswith("text/csv")
    lines = list(csv.reader(io.StringIO(paper.text)))
    assert len(lines) == 42 and {len(line) for line in lines} == {14}
    full = await client.get(f"{url}/csv", params={"layout": "full"})
    assert full.text.startswith("trial_id,index,phase,direction,commanded_steps")
    assert (await client.get(f"{url}/csv", params={"layout": "wide"})).status_code == 422
    # a completed trial cannot be paused or resumed
    for action in ("pause", "resume", "abort"):
        conflict = await client.post(f"{url}/{action}", headers=AUTH)
        assert conflict.status_code == 409 and "completed" in conflict.json()["detail"]


@pytest.mark.parametrize(("body", "field"), [
    ({"section": 9}, "section"),
    ({"section": 1, "max_steps": 1000, "increment": 30}, "max_steps"),
    ({"section": 1, "increment": 0}, "increment"),
    ({"section": 1, "settle_s": 11}, "settle_s"),
    ({"section": 1, "samples_per_step": 0}, "samples_per_step"),
    ({"section": 1, "frames_per_step": 31}, "frames_per_step"),
    ({"section": 1, "direction": "sideways"}, "direction"),
    ({"section": 1, "colour": "red"}, "colour"),
    ({"direction": "both"}, "section"),
    ({"section": 3, "pattern": "scan", "scan_levels": 0}, "scan_levels"),
    ({"section": 3, "pattern": "scan", "scan_depths": 99}, "scan_depths"),
    ({"section": 3, "pattern": "scan", "scan_max_mm": 120.0}, "scan_max_mm"),
])
async def test_invalid_parameters_are_422_naming_the_field(
        client: httpx.AsyncClient, body: dict[str, Any], field: str) -> None:
    answer = await client.post("/api/trials", json=body, headers=AUTH)
    assert answer.status_code == 422
    detail = answer.json()["detail"]
    assert any(field in e["loc"] for e in detail), detail


async def test_bad_input_is_never_a_500(client: httpx.AsyncClient) -> None:
    for payload in ("not json", "[1, 2]", "null", '{"section": "1e999"}'):
        answer = await client.post("/api/trials", content=payload, headers={
            **AUTH, "content-type": "application/json"})
        assert answer.status_code == 422, (payload, answer.text)
    assert (await client.get("/api/trials/abc")).status_code == 422
    assert (await client.get("/api/trials/99999999999999999999")).status_code == 422
    assert (await client.get("/api/trials/12345")).status_code == 404
    assert (await client.post("/api/trials/12345/pause", headers=AUTH)).status_code == 404
    assert (await client.get("/api/trials/12345/csv")).status_code == 404
    assert (await client.get("/api/trials/12345/rows")).status_code == 404
    assert (await client.get("/api/campaigns/7")).status_code == 404
    assert (await client.get("/api/campaigns/7/archive")).status_code == 404
    assert (await client.post("/api/campaigns", json={"sections": [0]},
                              headers=AUTH)).status_code == 422


async def test_state_changes_need_the_token(client: httpx.AsyncClient) -> None:
    assert (await client.post("/api/trials", json={"section": 1})).status_code == 401
    assert (await client.post("/api/trials", json={"section": 1},
                              headers={"Authorization": "Bearer nope"})).status_code == 403
    assert (await client.post("/api/campaigns", json={})).status_code == 401
    assert (await client.post("/api/trials/1/abort")).status_code == 401
    assert (await client.get("/api/trials")).status_code == 200


async def test_pause_resume_abort_over_http(client: httpx.AsyncClient) -> None:
    created = (await client.post("/api/trials", json={"section": 1, **SMALL, "max_steps": 400},
                                 headers=AUTH)).json()
    url = f"/api/trials/{created['id']}"
    await wait_state(client, url, {"running"})
    assert (await client.post(f"{url}/pause", headers=AUTH)).status_code == 200
    paused = await wait_state(client, url, {"paused"})
    assert paused["reason"] == "paused by request"
    assert (await client.post(f"{url}/resume", headers=AUTH)).status_code == 200
    await wait_state(client, url, {"running", "completed"})
    assert (await client.post(f"{url}/abort", headers=AUTH)).status_code == 200
    ended = await wait_state(client, url, {"aborted", "completed"})
    if ended["state"] == "aborted":
        assert ended["reason"] == "aborted by request"


async def test_a_campaign_over_http_with_its_archive(client: httpx.AsyncClient) -> None:
    body = {"sections": [3, 5], "repeats": 1, **SMALL, "max_steps": 50}
    answer = await client.post("/api/campaigns", json=body, headers=AUTH)
    assert answer.status_code == 201, answer.text
    campaign = answer.json()
    url = f"/api/campaigns/{campaign['id']}"
    assert len(campaign["trials"]) == 2
    done = await wait_state(client, url, {"completed", "failed", "aborted"})
    assert done["state"] == "completed" and done["progress"]["done"] == 22
    assert [c["id"] for c in (await client.get("/api/campaigns")).json()] == [campaign["id"]]
    archive = await client.get(f"{url}/archive")
    assert archive.status_code == 200
    with zipfile.ZipFile(io.BytesIO(archive.content)) as zf:
        names = zf.namelist()
    assert "manifest.json" in names and sum(n.startswith("paper/") for n in names) == 2
    assert (await client.post(f"{url}/resume", headers=AUTH)).status_code == 409
