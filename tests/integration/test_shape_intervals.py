"""The real daemon's frames carry each joint's 90 % radius when the model has a calibration
(the shipped ones do, `make model`), and not when it has none; /api/shape carries it too. A
model with a partner rule (the shipped depth and full models) gets radii that follow the
reading; without its partner file, its fixed ones."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect

from cdmsense.config import Settings
from cdmsense.estimator.intervals import partner_of, radii_of
from cdmsense.estimator.model import OnnxModel
from support.daemon import FAST_TWIN, DaemonProcess, running_daemon, wait_until

pytestmark = pytest.mark.slow

MODELS = Path(__file__).resolve().parents[2] / "models"
SECTION_2 = round(Settings().section_depths_mm[1] / Settings().mm_per_count)


async def answered_frame(daemon: DaemonProcess, timeout_s: float = 20.0) -> dict[str, Any]:
    """The first frame whose joints are current estimates (the sensors at a section)."""
    url = daemon.base_url.replace("http://", "ws://") + "/ws/shape"
    deadline = time.monotonic() + timeout_s
    async with connect(url, compression=None) as ws:
        while time.monotonic() < deadline:
            frame: dict[str, Any] = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
            if frame["model_state"] == "answering" and any(not j["stale"]
                                                           for j in frame["joints"]):
                return frame
    raise AssertionError("no frame with a current estimate")


# The daemons' twins run 10x fast (FAST_TWIN): these tests are about what a frame carries, and
# the racks' slide to section 2 (3.7 s at 1x) was most of their time.
def at_section_2(daemon: DaemonProcess, client: httpx.Client) -> None:
    assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 15)
    moved = client.post("/api/rig/slide", json={"side": "B", "target": SECTION_2, "wait": True},
                        headers=daemon.auth, timeout=60)
    assert moved.status_code == 200, moved.text


async def test_the_depth_model_without_a_camera_gives_all_joints_with_their_radii(
        tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none",
                        env=FAST_TWIN) as daemon, \
            daemon.client() as client:
        at_section_2(daemon, client)
        frame = await answered_frame(daemon)
        assert client.get("/api/status").json()["model"]["active"] == "depth"
        assert [j["n"] for j in frame["joints"]] == [1, 2, 3, 4, 5]
        # The shipped depth model's radii follow the reading: its partner (the full model)
        # is beside it, so each is q·(floor + the distance between the two estimates) on the
        # frame's own sample (estimator.intervals.PartnerRadii), not the fixed per-joint one.
        rule = partner_of(json.loads((MODELS / "depth.json").read_text()))
        assert rule is not None and rule.model == "full"
        s = frame["sample"]
        reading = (s["rl"], s["rr"], s["el_mm"], s["er_mm"])
        expected = rule.radii(OnnxModel(MODELS / "depth.onnx").predict_one(*reading),
                              OnnxModel(MODELS / "full.onnx").predict_one(*reading))
        got = [j["r90_mm"] for j in frame["joints"]]
        assert got == pytest.approx([r for r in expected if r is not None], abs=2e-3)
        fixed = radii_of(json.loads((MODELS / "depth.json").read_text()))
        assert fixed is not None and got != [round(r, 3) for r in fixed if r is not None]
        assert frame["camera"] == "none" and frame["truth"] is None
        latest = client.get("/api/shape").json()["latest"]
        assert all("r90_mm" in j for j in latest["joints"])


async def test_a_model_without_a_calibration_gives_no_radius(tmp_path: Path) -> None:
    user = tmp_path / "models"
    user.mkdir()
    (user / "plain.onnx").write_bytes((MODELS / "fast.onnx").read_bytes())
    sidecar = json.loads((MODELS / "fast.json").read_text())
    sidecar.pop("intervals")
    sidecar["name"] = "plain"
    (user / "plain.json").write_text(json.dumps(sidecar))
    with running_daemon(tmp_path, "--rig", "sim", "--model", str(user / "plain.onnx"),
                        env=FAST_TWIN) as daemon, \
            daemon.client() as client:
        at_section_2(daemon, client)
        frame = await answered_frame(daemon)
        fresh = [j for j in frame["joints"] if not j["stale"]]
        assert 2 in [j["n"] for j in fresh]  # (joint 1 too, from the start, until it ages)
        assert all("r90_mm" not in j for j in frame["joints"])
