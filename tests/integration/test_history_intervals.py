"""The real daemon with the shipped history model (``--model models/history.onnx``) streams each
estimate with its calibrated 90 % radius, the one models/history.json carries (issue 15 item 4;
before the history model had its calibration, its joints had none)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from cdmsense.config import Settings
from cdmsense.estimator.intervals import radii_of
from support.daemon import DaemonProcess, running_daemon, wait_until
from support.shape_frames import shape_frames

pytestmark = pytest.mark.slow

MODEL = Path(__file__).resolve().parents[2] / "models" / "history.onnx"
SECTION_2 = round(Settings().section_depths_mm[1] / Settings().mm_per_count)


def current_estimate(frame: dict[str, Any]) -> bool:
    """A frame with a current estimate of the section's joint."""
    return bool(frame["model_state"] == "answering" and frame["at_section"] and any(
        j["n"] == frame["section"] and not j["stale"] for j in frame["joints"]))


async def estimate_frames(daemon: DaemonProcess, want: int, timeout_s: float = 30.0
                          ) -> list[dict[str, Any]]:
    return await shape_frames(daemon.base_url, want, current_estimate, timeout_s)


async def test_the_history_model_streams_its_calibrated_radius(tmp_path: Path) -> None:
    radii = radii_of(json.loads(MODEL.with_suffix(".json").read_text()), "history")
    assert radii is not None, "models/history.json has no usable intervals block"
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none",
                        "--model", str(MODEL)) as daemon, daemon.client() as client:
        assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 15)
        assert client.get("/api/status").json()["model"]["active"] == "history"
        moved = client.post("/api/rig/slide", json={"side": "B", "target": SECTION_2,
                                                    "wait": True},
                            headers=daemon.auth, timeout=60)
        assert moved.status_code == 200, moved.text
        frames = await estimate_frames(daemon, 5)
        assert len(frames) == 5, f"only {len(frames)} frames with a current estimate"
        for frame in frames:
            current = [j for j in frame["joints"] if j["n"] == 2 and not j["stale"]]
            assert current, frame["joints"]
            # DESIGN §6: the joint's r90_mm, to 3 decimals, the sidecar's radius of joint 2.
            assert current[0]["r90_mm"] == round(radii[1] or -1.0, 3), current[0]
            assert all(j["r90_mm"] == round(radii[j["n"] - 1] or -1.0, 3)
                       for j in frame["joints"] if "r90_mm" in j)
        latest = client.get("/api/shape").json()["latest"]
        two = next(j for j in latest["joints"] if j["n"] == 2)
        assert two["r90_mm"] == round(radii[1] or -1.0, 3)
