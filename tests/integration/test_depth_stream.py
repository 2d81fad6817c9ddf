"""The real daemon on the twin with the shipped depth model: between two sections, where the
section models have no answer, every frame still carries all five joints from the model
(issue 15). With the full model the same place has no estimate (its gate is unchanged)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect

from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = pytest.mark.slow

MODELS = Path(__file__).resolve().parents[2] / "models"
BETWEEN_MM = 47.0  # sections 2 and 3 sit at 37.32 and 56.96 mm: ~10 mm from each
MM_PER_COUNT = 0.02


def connected(daemon: DaemonProcess) -> bool:
    with daemon.client() as client:
        return bool(client.get("/api/status").json()["rig"]["connected"])


def slide_between(daemon: DaemonProcess) -> None:
    with daemon.client() as client:  # a 47 mm slide at 10 mm/s: 5 s of the 10 s timeout
        assert wait_until(lambda: connected(daemon), 15)
        answer = client.post("/api/rig/slide", headers=daemon.auth, json={
            "side": "B", "target": round(BETWEEN_MM / MM_PER_COUNT), "wait": True})
        assert answer.status_code == 200, answer.text
        answer = client.post("/api/rig/move", headers=daemon.auth,
                             json={"actuator": "A", "target": 600})
        assert answer.status_code == 200, answer.text


async def frames_between(daemon: DaemonProcess, seconds: float, after_s: float = 0.0
                         ) -> list[dict[str, Any]]:
    """Frames of the sensors between the sections, for ``seconds`` from ``after_s`` after the
    bend is on."""
    url = daemon.base_url.replace("http://", "ws://") + "/ws/shape"
    out: list[dict[str, Any]] = []
    async with connect(url, compression=None) as ws:
        async with asyncio.timeout(30):  # the bend reaches its target
            while True:
                frame = json.loads(await ws.recv())
                if frame["sample"]["ma"] >= 600:
                    break
        start = time.monotonic() + after_s
        while time.monotonic() < start:
            await ws.recv()
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                out.append(json.loads(await asyncio.wait_for(ws.recv(), left)))
            except TimeoutError:
                break
    return out


@pytest.mark.serial
async def test_the_depth_model_answers_between_sections(tmp_path: Path) -> None:
    model = MODELS / "depth.onnx"
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none", "--model",
                        str(model)) as daemon:
        with daemon.client() as client:
            assert client.get("/api/status").json()["model"]["active"] == "depth"
        slide_between(daemon)
        frames = await frames_between(daemon, 1.5)
    assert len(frames) >= 15, len(frames)  # 20 Hz
    for frame in frames:
        depth = (frame["sample"]["el_mm"] + frame["sample"]["er_mm"]) / 2
        assert abs(depth - BETWEEN_MM) < 3.0 and frame["at_section"] is False, frame["sample"]
        joints = {j["n"]: j for j in frame["joints"]}
        assert sorted(joints) == [1, 2, 3, 4, 5], frame["joints"]
        assert all(j["source"] == "model" and not j["stale"] and j["age_ms"] < 500
                   for j in joints.values())
        assert frame["model_state"] == "answering"
        # Bent towards +y by actuator A: the joints rise from base to tip.
        ys = [joints[k]["y"] for k in range(1, 6)]
        assert ys == sorted(ys) and ys[-1] > 5.0, ys
    seqs = [f["seq"] for f in frames]
    assert len(set(seqs)) == len(seqs)


async def test_the_full_model_still_has_no_answer_between_sections(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none", "--model",
                        str(MODELS / "full.onnx")) as daemon:
        slide_between(daemon)
        # Past the stream's 2 s: an estimate from passing section 2 is stale by then.
        frames = await frames_between(daemon, 0.5, after_s=2.5)
    # What it said while the racks passed sections 1 and 2 only ages there: no fresh estimate.
    assert frames and all(f["at_section"] is False for f in frames)
    assert all(j["stale"] for f in frames for j in f["joints"]), frames[-1]["joints"]
