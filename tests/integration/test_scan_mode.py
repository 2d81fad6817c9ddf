"""The daemon's scan mode on the twin with an obstacle (issue 15): start a scan, the frames
carry five joints from the scan fusion; an e-stop ends it and nothing moves afterwards."""

from __future__ import annotations

import asyncio
import dataclasses
import shutil
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from pydantic import SecretStr

from cdmsense.config import REPO_ROOT, Settings
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld
from support.polling import until
from support.twin import SCALE, link_timing, running_app, twin_rig

TOKEN = "scan-test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SHIPPED = REPO_ROOT / "models" / "scan-fusion.json"


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[tuple[httpx.AsyncClient, TwinWorld]]:
    (tmp_path / "models").mkdir()
    shutil.copy(SHIPPED, tmp_path / "models" / "scan-fusion.json")  # the user's models
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    # The realistic twin the shipped reading model was fitted on, with a block beside the body.
    # The obstacle's contact solve runs on the twin's loop (seconds of CPU a full bend on a
    # loaded machine): a watchdog of 30 s real time keeps it a watchdog, not a test flake.
    # The link, likewise, is patient with a twin that blocks the loop for seconds.
    params = TwinParams.realistic(11, obstacle_mm=(30.0, 75.0, 9.3), watchdog_s=3000.0)
    twin = twin_rig(SCALE, params)
    timing = dataclasses.replace(link_timing(SCALE), stale_after_s=20.0, ack_timeout_s=10.0)
    twin = dataclasses.replace(twin, parts=dataclasses.replace(twin.parts, timing=timing))
    async with running_app(settings, twin) as daemon:
        yield daemon.client, twin.world


async def test_a_scan_fuses_five_joints_and_the_e_stop_ends_it_for_good(
        rig: tuple[httpx.AsyncClient, TwinWorld]) -> None:
    client, world = rig
    assert (await client.get("/api/scan")).json()["state"] == "idle"
    assert (await client.post("/api/scan/start", json={})).status_code == 401
    moved = await client.post("/api/rig/move", json={"actuator": "A", "target": 1000,
                                                     "wait": True}, headers=AUTH)
    assert moved.status_code == 200, moved.text
    await until(client, "/api/status", lambda b: b["rig"]["connected"])
    started = await client.post("/api/scan/start", json={}, headers=AUTH)
    assert started.status_code == 200, started.text
    assert started.json()["state"] == "scanning"
    again = await client.post("/api/scan/start", json={}, headers=AUTH)
    assert again.status_code == 409 and "already" in again.text
    # The racks are the scan's: no SLIDE, HOME or ZERO under it (MOVE sets the bend).
    for path, body in (("/api/rig/slide", {"side": "B", "target": 100}),
                       ("/api/rig/zero", None), ("/api/rig/home", {"side": "B"})):
        answer = await client.post(path, json=body, headers=AUTH)
        assert answer.status_code == 409 and "scan" in answer.text, (path, answer.text)
    await until(client, "/api/scan", lambda s: s["stops_done"] >= 14)
    shape = await until(client, "/api/shape", lambda b: b["latest"] is not None
                        and len(b["latest"]["joints"]) == 5
                        and all(j["source"] == "scan" for j in b["latest"]["joints"]))
    frame = shape["latest"]
    assert frame["scan"]["state"] == "scanning" and frame["scan"]["depth_mm"] is not None
    assert [j["n"] for j in frame["joints"]] == [1, 2, 3, 4, 5]
    # Bent toward +y (actuator A) into the block: the fused joints are the twin's, within
    # a few mm (the camera-free whole shape, from the sweep's readings alone).
    fused = np.array([[j["x"], j["y"]] for j in frame["joints"]])
    err = np.linalg.norm(fused - world.joint_positions_mm(), axis=1)
    assert fused[4, 1] > 4.0
    assert err.mean() < 2.5 and err.max() < 4.0, err
    # Each scan joint carries its 90 % radius (the filter's covariance times the shipped
    # reading model's calibrated per-joint scale), wider at the tip than at the base. This twin
    # runs 100x: a stop takes ~100 s of twin time, over which the filter lets the held shape
    # drift, so the radii are wider than at the rig's pace.
    r90 = np.array([j["r90_mm"] for j in frame["joints"]])
    assert np.all(np.isfinite(r90)) and np.all(r90 > 0) and r90[4] > r90[0], r90
    # A 90 % interval leaves one joint in ten outside it, so one frame's five joints are not
    # all inside (coverage is measured over trials in docs/data/scan-intervals.json); here most
    # joints are inside and none is far out.
    assert np.sum(err <= r90) >= 3 and np.all(err <= 2.0 * r90), (err, r90)
    # E-stop: the scan ends at once, the racks stop and stay.
    assert (await client.post("/api/rig/stop")).status_code == 200
    ended = await until(client, "/api/scan", lambda s: s["state"] == "idle", 10.0)
    assert "e-stop" in ended["ended"]
    await asyncio.sleep(0.3)
    where = (world.rfs_tip_depth_mm(), world.actuator_steps())
    assert not world.moving
    refused = await client.post("/api/scan/start", json={}, headers=AUTH)
    assert refused.status_code == 409 and "e-stop" in refused.text.lower()
    assert (await client.post("/api/rig/reset", headers=AUTH)).status_code == 200
    await asyncio.sleep(1.0)  # 100 s of twin time: nothing restarts by itself
    assert (await client.get("/api/scan")).json()["state"] == "idle"
    assert (world.rfs_tip_depth_mm(), world.actuator_steps()) == where
    assert not world.moving


async def test_bad_scan_bodies_are_422_and_a_bounded_scan_ends_by_itself(
        rig: tuple[httpx.AsyncClient, TwinWorld]) -> None:
    client, _ = rig
    for body in ({"sweeps": 0}, {"sweeps": "x"}, {"other": 1}, {"sweeps": 1.5}):
        answer = await client.post("/api/scan/start", json=body, headers=AUTH)
        assert answer.status_code == 422, (body, answer.text)
    started = await client.post("/api/scan/start", json={"sweeps": 1}, headers=AUTH)
    assert started.status_code == 200, started.text
    done = await until(client, "/api/scan", lambda s: s["state"] == "idle")
    assert done["sweeps_done"] == 1 and done["stops_done"] == 23
    assert done["ended"] == "1 sweeps done"
    stopped = await client.post("/api/scan/stop", headers=AUTH)
    assert stopped.status_code == 200 and stopped.json()["state"] == "idle"


async def test_no_rack_motors_or_no_reading_model_is_a_clear_409(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    # No reading model anywhere (the test daemon's models folder is empty).
    async with running_app(settings, twin_rig(SCALE)) as daemon:
        assert (await daemon.client.get("/api/scan")).json()["state"] == "unavailable"
        answer = await daemon.client.post("/api/scan/start", json={}, headers=AUTH)
        assert answer.status_code == 409 and "reading model" in answer.text
    (tmp_path / "models").mkdir()
    shutil.copy(SHIPPED, tmp_path / "models" / "scan-fusion.json")
    no_motors = TwinParams.realistic(12, slide=False, watchdog_s=3000.0)
    async with running_app(settings, twin_rig(SCALE, no_motors)) as daemon:
        assert (await daemon.client.get("/api/scan")).json()["state"] == "idle"
        answer = await daemon.client.post("/api/scan/start", json={}, headers=AUTH)
        assert answer.status_code == 409 and "motorised racks" in answer.text
        assert (await daemon.client.get("/api/scan")).json()["state"] == "idle"
