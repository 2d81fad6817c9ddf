"""The daemon with the shipped history model active (``--model models/history.onnx``): the shape
stream feeds it sample by sample and streams its estimates; a rig that goes away and comes back
(the twin's process killed and started again on the same link) resets its state."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import DaemonProcess, running_daemon, wait_until
from support.shape_frames import shape_frames

pytestmark = pytest.mark.slow

MODEL = Path(__file__).resolve().parents[2] / "models" / "history.onnx"
SECTION_2_COUNTS = round(37.32 / 0.02)  # section 2's depth at the default 0.02 mm a count


def to_section_2(daemon: DaemonProcess, client: httpx.Client) -> None:
    """The sensors to section 2 (the network answers only at a section)."""
    answer = client.post("/api/rig/slide", json={"side": "B", "target": SECTION_2_COUNTS,
                                                 "wait": True}, headers=daemon.auth,
                         timeout=30)
    assert answer.status_code == 200, answer.text


def sim_rig(link: Path) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    proc = subprocess.Popen([sys.executable, "-m", "cdmsense.cli", "sim-rig", "--link",
                             str(link)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    assert wait_until(link.exists, 15), "sim-rig did not create its link"
    return proc


def status(client: httpx.Client) -> dict[str, Any]:
    return dict(client.get("/api/status").json())


def fresh_estimate(frame: dict[str, Any]) -> bool:
    """A frame carrying a fresh model estimate of the section's joint."""
    return bool(frame["at_section"] and any(
        j["n"] == frame["section"] and not j["stale"] and j["age_ms"] < 200
        for j in frame["joints"]))


async def estimates(daemon: DaemonProcess, want: int, timeout_s: float = 20.0
                    ) -> list[dict[str, Any]]:
    return await shape_frames(daemon.base_url, want, fresh_estimate, timeout_s)


async def test_history_model_streams_and_resets_on_reconnect(tmp_path: Path) -> None:
    link = tmp_path / "rig.tty"
    twin = sim_rig(link)
    try:
        with running_daemon(tmp_path / "d", "--rig", str(link), "--camera", "none",
                            "--model", str(MODEL)) as daemon, daemon.client() as client:
            assert wait_until(lambda: status(client)["rig"]["connected"], 15)
            model = status(client)["model"]
            assert model["active"] == "history", model
            to_section_2(daemon, client)
            frames = await estimates(daemon, 20)
            assert len(frames) == 20, f"only {len(frames)} frames with an estimate"
            for f in frames:
                (joint,) = (j for j in f["joints"] if j["n"] == f["section"] == 2)
                assert joint["source"] == "model" and abs(joint["y"]) < 5.0  # straight
            before = status(client)["model"]
            assert before["calls"] >= 20 and before["history_resets"]["link"] >= 1
            # The rig goes away for real and comes back on the same link.
            twin.send_signal(signal.SIGKILL)
            twin.communicate(timeout=10)  # reaped, its pipe closed
            assert wait_until(lambda: not status(client)["rig"]["connected"], 15)
            link.unlink(missing_ok=True)  # a killed sim-rig leaves its symlink behind
            twin = sim_rig(link)
            assert wait_until(lambda: status(client)["rig"]["connected"], 20)
            to_section_2(daemon, client)
            after = status(client)["model"]
            # Lost, then connected: each reset the history.
            assert after["history_resets"]["link"] >= before["history_resets"]["link"] + 2
            assert len(await estimates(daemon, 10)) == 10  # and it answers again
            assert status(client)["model"]["calls"] > before["calls"]
    finally:
        twin.send_signal(signal.SIGINT)
        try:
            twin.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            twin.kill()
            twin.communicate(timeout=5)
