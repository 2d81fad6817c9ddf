"""A trial started while the scan mode holds the rig says it waits for the scan, and waits.

The scan mode takes the trial manager's admission of a manual command for as long as it runs
(until ``POST /api/scan/stop``, by default never), so a trial queued meanwhile does not start.
The queue used to call it "starting now" and the dashboard toasted "trial N starting": a
dashboard that pretends (issue 11, item 4).
"""

from __future__ import annotations

import asyncio
import shutil
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.config import REPO_ROOT, Settings
from support.polling import until
from support.twin import SCALE, SMALL, running_app, twin_params, twin_rig

TOKEN = "scan-queue-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    (tmp_path / "models").mkdir()
    shutil.copy(REPO_ROOT / "models" / "scan-fusion.json", tmp_path / "models")
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    async with running_app(settings, twin_rig(SCALE, twin_params(11))) as daemon:
        yield daemon.client


async def test_a_trial_queued_under_a_scan_says_so_and_waits_for_it(
        client: httpx.AsyncClient) -> None:
    started = await client.post("/api/scan/start", json={}, headers=AUTH)
    assert started.status_code == 200, started.text
    created = await client.post("/api/trials", json={"section": 2, **SMALL}, headers=AUTH)
    assert created.status_code == 201, created.text
    trial = created.json()
    assert trial["state"] == "queued"
    assert "scan" in trial["queue"]["waiting_for"], trial["queue"]
    assert trial["queue"]["waiting_for"] != "starting now"
    queue = (await client.get("/api/trials/queue")).json()
    assert [q["id"] for q in queue] == [trial["id"]] and "scan" in queue[0]["waiting_for"]
    # It waits (a second of real time is 100 s of twin time): the scan holds the rig.
    await asyncio.sleep(1.0)
    assert (await client.get("/api/scan")).json()["state"] in ("scanning", "stopping")
    assert (await client.get(f"/api/trials/{trial['id']}")).json()["state"] == "queued"
    # Once the scan ends, the trial runs to its end.
    assert (await client.post("/api/scan/stop", headers=AUTH)).status_code == 200
    await until(client, "/api/scan", lambda s: s["state"] == "idle")
    done = await until(client, f"/api/trials/{trial['id']}",
                       lambda t: t["state"] in ("completed", "failed", "aborted"))
    assert done["state"] == "completed", done


async def test_a_scan_is_refused_while_a_trial_runs_naming_it(client: httpx.AsyncClient) -> None:
    # The other way round: the scan slides the racks a trial measures at (issue 11, item 3).
    created = (await client.post("/api/trials", json={"section": 1, **SMALL, "max_steps": 600},
                                 headers=AUTH)).json()
    await until(client, f"/api/trials/{created['id']}",
                lambda t: t["state"] == "running" and t["progress"]["done"] >= 2)
    refused = await client.post("/api/scan/start", json={}, headers=AUTH)
    assert refused.status_code == 409, refused.text
    assert f"trial {created['id']} is running" in refused.json()["detail"]
    assert (await client.get("/api/scan")).json()["state"] == "idle"
    await client.post(f"/api/trials/{created['id']}/abort", headers=AUTH)
    done = await until(client, f"/api/trials/{created['id']}",
                       lambda t: t["state"] in ("completed", "failed", "aborted"))
    assert done["state"] == "aborted", done
