"""Issue 16 after issue 15: a recording made with the depth model and a scan (the newer optional
keys: ``r90_mm`` per joint, ``s_mm``, the frame's ``scan``, joints of source ``scan``) is
described by its schema, exports to a ROS 2 bag and Parquet, and replays: the whole run's file
rebuilds the trial it holds with its spec (section, depth) and the same rows.

One daemon, no camera (so the depth model draws the shape), ``--record``: a trial at a depth
between sections, then a short scan; then a second daemon replays the run's file at 4x. What is
checked is what the files hold, not how long anything takes: the twin runs 10x fast
(``support.daemon.FAST_TWIN``; the slide to the depth and the scan's sweep were most of the
test's 25 s).
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from cdmsense.recording import topics as tp
from support.daemon import FAST_TWIN, running_daemon, wait_until

pytestmark = pytest.mark.slow

DEPTH_MM = 47.0  # between sections 2 (37.3 mm) and 3 (57.0 mm): only a depth model answers
SPEC = {"section": 3, "depth_mm": DEPTH_MM, "direction": "positive", "max_steps": 30,
        "increment": 10, "settle_s": 0.05, "samples_per_step": 4, "frames_per_step": 0}
ROWS = 7  # 0..30 by 10 and back 20..0


def _messages(path: Path) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def _undeclared(value: Any, schema: dict[str, Any], where: str) -> list[str]:
    """Keys of ``value`` its JSON Schema does not declare (recursively through objects/arrays)."""
    out: list[str] = []
    if isinstance(value, dict) and "properties" in schema:
        for key, item in value.items():
            sub = schema["properties"].get(key)
            if sub is None:
                out.append(f"{where}.{key}")
            else:
                out += _undeclared(item, sub, f"{where}.{key}")
    elif isinstance(value, list) and isinstance(schema.get("items"), dict):
        for item in value:
            out += _undeclared(item, schema["items"], f"{where}[]")
    return out


def test_a_depth_and_scan_recording_exports_and_replays(tmp_path: Path) -> None:
    data = tmp_path / "live"
    with running_daemon(data, "--rig", "sim", "--camera", "none", "--record",
                        env=FAST_TWIN) as daemon, \
            daemon.client() as client:
        assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 60)
        assert client.get("/api/status").json()["model"]["active"] == "depth"
        r = client.post("/api/trials", json=SPEC, headers=daemon.auth)
        assert r.status_code == 201, r.text
        trial_id = r.json()["id"]
        assert wait_until(lambda: client.get(f"/api/trials/{trial_id}").json()["state"]
                          in ("completed", "failed", "aborted"), 120)
        assert client.get(f"/api/trials/{trial_id}").json()["state"] == "completed"
        rows = client.get(f"/api/trials/{trial_id}/rows").json()["rows"]
        pq_rows = client.get(f"/api/trials/{trial_id}/parquet")
        pq_samples = client.get(f"/api/trials/{trial_id}/parquet", params={"table": "samples"})
        assert pq_rows.status_code == pq_samples.status_code == 200
        started = client.post("/api/scan/start", json={}, headers=daemon.auth)
        assert started.status_code == 200, started.text
        assert wait_until(lambda: client.get("/api/scan").json()["stops_done"] >= 4, 120)
        assert wait_until(lambda: any(
            j["source"] == "scan" for j in (client.get("/api/shape").json()["latest"]
                                           or {"joints": []})["joints"]), 30)
        client.post("/api/scan/stop", headers=daemon.auth)
        assert wait_until(lambda: client.get("/api/scan").json()["state"] == "idle", 60)
    assert len(rows) == ROWS
    (run_file,) = (data / "recordings").glob("run-*.mcap")
    trial_file = data / "recordings" / f"trial-{trial_id:06d}.mcap"

    # The recording: the new keys are there, and its schema declares every key it holds.
    recorded = _messages(run_file)
    estimates = recorded[tp.ESTIMATE]
    model_joints = [j for m in estimates for j in m["joints"] if j["source"] == "model"]
    scanned = [m for m in estimates if "scan" in m]
    assert model_joints and all("r90_mm" in j and "s_mm" in j for j in model_joints)
    assert scanned and all(j["source"] == "scan" for m in scanned[-3:] for j in m["joints"])
    assert len(scanned[-1]["joints"]) == 5 and recorded[tp.SHAPE]
    undeclared = {key for m in estimates for key in _undeclared(m, tp.ESTIMATE_SCHEMA, "")}
    assert not undeclared, f"keys of /estimate its schema does not declare: {undeclared}"

    # Parquet: rows as the store has them (the depth is in E_L/E_R), every sample.
    import pyarrow.parquet as pq

    table = pq.read_table(io.BytesIO(pq_rows.content)).to_pylist()
    assert [t["E_L_mm"] for t in table] == [w["E_L"] for w in rows]
    assert abs(table[0]["E_L_mm"] - DEPTH_MM) < 1.0
    trial_recorded = _messages(trial_file)
    assert pq.read_table(io.BytesIO(pq_samples.content)).num_rows == len(
        trial_recorded[tp.SAMPLE])

    # ROS 2 bag: every estimate of the depth model as a PoseArray (its radii left out).
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "bag"
    done = subprocess.run([sys.executable, "-m", "cdmsense.cli", "export-rosbag", str(trial_id),
                           "--out", str(bag), "--data-dir", str(data)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    poses = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic == "/cdm/joints/estimate":
                poses.append(reader.deserialize(raw, conn.msgtype))
    assert len(poses) == len(trial_recorded[tp.ESTIMATE])
    assert all(len(p.poses) == 5 for p in poses)

    # The whole run's file replays: its trial rebuilt with its spec and the same rows.
    with running_daemon(tmp_path / "replayed", "--rig", f"replay:{run_file}", "--speed", "4"
                        ) as daemon, daemon.client() as client:
        def replayed() -> list[dict[str, Any]]:
            return [t for t in client.get("/api/trials").json()
                    if t["label"].startswith(f"replay of trial {trial_id}")]
        assert wait_until(lambda: any(t["state"] == "completed" for t in replayed()), 90), \
            client.get("/api/replay").json()
        (trial,) = replayed()
        again = client.get(f"/api/trials/{trial['id']}/rows").json()["rows"]
        shape = client.get("/api/shape").json()["latest"]
        # A recording cannot move: no scan, trial or campaign on a replay (a clear 409 at
        # once, not a trial that runs for ever waiting for its bend).
        refused = client.post("/api/scan/start", json={}, headers=daemon.auth)
        no_trial = client.post("/api/trials", json={"section": 2}, headers=daemon.auth)
        no_campaign = client.post("/api/campaigns", json={"sections": [1]}, headers=daemon.auth)
        labels = [t["label"] for t in client.get("/api/trials").json()]
    assert trial["section"] == 3 and trial["spec"]["depth_mm"] == DEPTH_MM
    assert shape is not None and shape["joints"]  # the depth model answers on the replay
    assert refused.status_code == 409 and "slide" in refused.text
    assert no_trial.status_code == no_campaign.status_code == 409, (no_trial.text,
                                                                    no_campaign.text)
    assert "cannot move" in no_trial.text and labels == [trial["label"]]
    assert [{k: v for k, v in g.items() if k != "trial_id"} for g in again] == [
        {k: v for k, v in w.items() if k != "trial_id"} for w in rows]
