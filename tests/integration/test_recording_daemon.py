"""Recording, Foxglove, exports and replay, against the real daemon on the twin.

One daemon run records a short trial (with the twin's camera, ``--record`` and the Foxglove
server); every file it leaves is read back with an independent reader (mcap's, rosbags' with
its own typestore, pyarrow) and compared with the store; then a second daemon replays the
trial's recording at 4x and must give the same rows.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import MCAP0_MAGIC

from support.daemon import running_daemon, start_daemon, wait_until
from support.foxglove_client import Capture, capture
from support.layout import layout_topics, panel_ids
from support.ports import free_port

pytestmark = pytest.mark.slow

SPEC = {"section": 3, "direction": "positive", "max_steps": 40, "increment": 10,
        "settle_s": 0.05, "samples_per_step": 4, "frames_per_step": 1}
ROWS = 9  # 0..40 by 10 (5) and back 30..0 (4)
MM_PER_COUNT = 0.02
SENSOR_KEYS = ("E_L", "E_R", "R_L", "R_R", "E_L_sd", "E_R_sd", "R_L_sd", "R_R_sd", "n_samples")


@dataclass
class Run:
    data: Path
    trial_id: int
    rows: list[dict[str, Any]]
    fox: Capture
    mcap_http: bytes
    parquet_rows: bytes
    parquet_samples: bytes
    status: dict[str, Any]


def _wait_state(client: Any, trial_id: int, timeout_s: float) -> str:
    def ended() -> bool:
        return bool(client.get(f"/api/trials/{trial_id}").json()["state"] in (
            "completed", "failed", "aborted"))
    assert wait_until(ended, timeout_s), "the trial did not end"
    return str(client.get(f"/api/trials/{trial_id}").json()["state"])


def finished_mcap(path: Path) -> bool:
    """The file ends with MCAP's closing magic: its writer has finished it."""
    try:
        with path.open("rb") as f:
            f.seek(0, 2)
            if f.tell() < 2 * len(MCAP0_MAGIC):
                return False
            f.seek(-len(MCAP0_MAGIC), 2)
            return f.read() == MCAP0_MAGIC
    except FileNotFoundError:
        return False


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    data = tmp_path_factory.mktemp("recorded")
    fox_port = free_port()
    with running_daemon(data, "--rig", "sim", "--camera", "sim", "--record",
                        "--foxglove-port", str(fox_port)) as daemon, daemon.client() as client:
        assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 30)
        captured: list[Capture] = []
        stop = threading.Event()  # the viewer watches the whole trial
        listener = threading.Thread(target=lambda: captured.append(
            asyncio.run(capture(fox_port, 120, stop=stop))))
        listener.start()
        r = client.post("/api/trials", json=SPEC, headers=daemon.auth)
        assert r.status_code == 201, r.text
        trial_id = r.json()["id"]
        assert _wait_state(client, trial_id, 90) == "completed"
        stop.set()
        listener.join(60)
        rows = client.get(f"/api/trials/{trial_id}/rows").json()["rows"]
        # The trial's file is finished in the writer's thread: its closing magic is the last
        # thing written (it was a fixed 1.5 s wait).
        trial_file = data / "recordings" / f"trial-{trial_id:06d}.mcap"
        assert wait_until(lambda: finished_mcap(trial_file), 30), "the trial's file stays open"
        status = client.get("/api/status").json()
        mcap_http = client.get(f"/api/trials/{trial_id}/mcap")
        assert mcap_http.status_code == 200
        pq_rows = client.get(f"/api/trials/{trial_id}/parquet")
        pq_samples = client.get(f"/api/trials/{trial_id}/parquet", params={"table": "samples"})
        assert pq_rows.status_code == pq_samples.status_code == 200
        assert client.get("/api/trials/999/mcap").status_code == 404
        assert client.get("/api/trials/1/parquet", params={"table": "x"}).status_code == 422
        assert client.get("/api/replay").status_code == 409
    return Run(data, trial_id, rows, captured[0], mcap_http.content, pq_rows.content,
               pq_samples.content, status)


def _messages(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a finished MCAP file through mcap's seeking reader (its index)."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema is not None
            assert schema.encoding == "jsonschema"
            out.setdefault(channel.topic, []).append((message.log_time,
                                                      json.loads(message.data)))
    return out


def _trial_file(run: Run) -> Path:
    return run.data / "recordings" / f"trial-{run.trial_id:06d}.mcap"


def test_the_trial_file_reads_back_and_matches_the_store(run: Run) -> None:
    path = _trial_file(run)
    assert path.read_bytes() == run.mcap_http
    msgs = _messages(path)
    assert len(run.rows) == ROWS
    recorded_rows = sorted((m["row"] for _, m in msgs["/trial/row"]), key=lambda r: r["index"])
    assert recorded_rows == run.rows
    samples = [m for _, m in msgs["/rig/sample"]]
    by_seq = {s["seq"]: s for s in samples}
    for _, m in msgs["/trial/row"]:  # each row names the samples it averaged: recompute it
        first, last = m["sample_seqs"]
        window = [by_seq[q] for q in range(first, last + 1)]
        assert len(window) == m["row"]["n_samples"] == SPEC["samples_per_step"]
        assert math.isclose(sum(s["rl"] for s in window) / len(window), m["row"]["R_L"])
        assert math.isclose(sum(s["er"] * MM_PER_COUNT for s in window) / len(window),
                            m["row"]["E_R"], abs_tol=1e-9)
    assert len(msgs["/signals"]) == len(samples) >= ROWS * SPEC["samples_per_step"]
    assert msgs["/signals"][0][1]["R_L"] == samples[0]["rl"]
    assert len(msgs["/estimate"]) > 0 and len(msgs["/shape"]) > 0 and len(msgs["/tf"]) > 0
    assert {t["child_frame_id"] for t in msgs["/tf"][-1][1]["transforms"]} == {
        "joint1", "joint2", "joint3", "joint4", "joint5", "tip"}
    image = msgs["/camera/image"][0][1]
    assert image["format"] == "jpeg" and base64.b64decode(image["data"])[:2] == b"\xff\xd8"
    states = [m["state"] for _, m in msgs["/events"] if m["topic"] == "trial.state"]
    assert states[0] == "running" and states[-1] == "completed"


def test_the_whole_run_file_holds_at_least_the_trial(run: Run) -> None:
    (run_file,) = (run.data / "recordings").glob("run-*.mcap")
    whole, trial = _messages(run_file), _messages(_trial_file(run))
    assert len(whole["/rig/sample"]) > len(trial["/rig/sample"])
    trial_seqs = {m["seq"] for _, m in trial["/rig/sample"]}
    assert trial_seqs <= {m["seq"] for _, m in whole["/rig/sample"]}


def test_the_recorder_costs_the_loop_little(run: Run) -> None:
    rec = run.status["recording"]
    assert rec["dropped"] == 0 and rec["errors"] == 0 and rec["rows_unmatched"] == 0
    assert rec["loop_cost_per_sample"]["n"] > 0  # the figure itself is a benchmark's


def test_parquet_reads_back_with_pyarrow(run: Run) -> None:
    import io

    import pyarrow.parquet as pq

    rows = pq.read_table(io.BytesIO(run.parquet_rows)).to_pylist()
    assert len(rows) == len(run.rows)
    for got, want in zip(rows, run.rows, strict=True):
        assert got["index"] == want["index"] and got["commanded_steps"] == want[
            "commanded_steps"]
        assert got["E_L_mm"] == want["E_L"] and got["R_R"] == want["R_R"]
        assert (got["x3_mm"], got["y3_mm"]) == tuple(want["joints_mm"][2])
    samples = pq.read_table(io.BytesIO(run.parquet_samples))
    recorded = _messages(_trial_file(run))["/rig/sample"]
    assert samples.num_rows == len(recorded)
    assert samples.column("seq").to_pylist() == [m["seq"] for _, m in recorded]
    assert samples.column("E_L_mm").to_pylist()[-1] == recorded[-1][1]["el"] * MM_PER_COUNT


def test_rosbag_export_reads_back_with_rosbags(run: Run, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "bag"
    done = subprocess.run([sys.executable, "-m", "cdmsense.cli", "export-rosbag",
                           str(run.trial_id), "--out", str(bag), "--data-dir", str(run.data)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    recorded = _messages(_trial_file(run))
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    got: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([bag], default_typestore=typestore) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    assert types == {"/cdm/joint_states": "sensor_msgs/msg/JointState",
                     "/cdm/joints/estimate": "geometry_msgs/msg/PoseArray",
                     "/cdm/joints/camera": "geometry_msgs/msg/PoseArray",
                     "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
                     "/cdm/events": "std_msgs/msg/String"}
    assert len(got["/cdm/joint_states"]) == len(recorded["/rig/sample"])
    assert len(got["/cdm/joints/estimate"]) == len(recorded["/estimate"])
    # The recording carries each joint's 90 % radius (issue 15); the export reads past it.
    assert any("r90_mm" in j for _, m in recorded["/estimate"] for j in m["joints"])
    assert len(got["/camera/image/compressed"]) == len(recorded["/camera/image"])
    assert len(got["/cdm/events"]) == len(recorded["/events"])
    log_ns, sample = recorded["/rig/sample"][-1]
    stamp_ns, js = got["/cdm/joint_states"][-1]
    assert list(js.name) == ["actuator_a_steps", "actuator_b_steps", "rack_left", "rack_right"]
    assert js.position[0] == sample["ma"]
    assert math.isclose(js.position[3], sample["er"] * MM_PER_COUNT / 1000.0)
    head = js.header.stamp.sec * 10**9 + js.header.stamp.nanosec
    assert head == stamp_ns and abs(head - log_ns) < 500_000_000  # device time near wall time
    est = got["/cdm/joints/estimate"][-1][1]
    assert len(est.poses) == 5 and est.header.frame_id == "cdm_base"


def _decode_protobuf(channel: dict[str, Any], data: bytes) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString(data)


def test_foxglove_server_advertises_and_sends_shape_signals_and_image(run: Run) -> None:
    fox = run.fox
    assert fox.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    channels = fox.by_topic()
    assert channels["/shape"]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert channels["/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert channels["/signals"]["encoding"] == "json"
    for topic in ("/shape", "/tf", "/signals", "/camera/image", "/events"):
        assert fox.messages.get(topic), f"no message on {topic}"
    signals = json.loads(fox.messages["/signals"][-1][1])
    assert set(signals) >= {"R_L", "R_R", "E_L", "E_R", "A", "B"}
    scenes = [_decode_protobuf(channels["/shape"], data) for _, data in fox.messages["/shape"]]
    assert all("estimate" in {e.id for e in s.entities} for s in scenes)
    # during the trial the sensors reach section 3: the curve then runs through the joints
    assert any(len(s.entities[0].lines[0].points) > 2 for s in scenes)
    assert any("camera" in {e.id for e in s.entities} for s in scenes)
    tf = _decode_protobuf(channels["/tf"], fox.messages["/tf"][-1][1])
    assert [t.parent_frame_id for t in tf.transforms][:2] == ["cdm_base", "joint1"]
    image = _decode_protobuf(channels["/camera/image"], fox.messages["/camera/image"][-1][1])
    assert image.format == "jpeg" and image.data[:2] == b"\xff\xd8"


def test_the_layout_shows_only_topics_the_server_and_the_recording_have(run: Run) -> None:
    advertised = set(run.fox.by_topic())
    recorded = set(_messages(_trial_file(run)))
    panels = layout_topics()
    assert panels.keys() == panel_ids(), "a configured panel is not placed, or vice versa"
    for panel, topics in panels.items():
        assert topics, f"{panel} shows no topic"
        assert topics <= advertised, f"{panel}: {topics - advertised} not advertised"
        assert topics <= recorded, f"{panel}: {topics - recorded} not in recordings"


def test_a_replay_at_4x_gives_the_same_rows(run: Run, tmp_path: Path) -> None:
    path = _trial_file(run)
    with running_daemon(tmp_path, "--rig", f"replay:{path}", "--speed", "4") as daemon, \
            daemon.client() as client:
        replay = client.get("/api/replay").json()
        assert replay["speed"] == 4 and replay["rows"] == ROWS
        assert client.post("/api/replay", json={"speed": 0}, headers=daemon.auth
                           ).status_code == 422
        assert client.post("/api/replay", json={"position_s": 1e9}, headers=daemon.auth
                           ).status_code == 422
        assert client.post("/api/replay", json={"paused": True}).status_code == 401

        def replayed() -> list[dict[str, Any]]:
            return [t for t in client.get("/api/trials").json()
                    if t["label"].startswith(f"replay of trial {run.trial_id}")]
        assert wait_until(lambda: any(t["state"] == "completed" for t in replayed()), 60), \
            client.get("/api/replay").json()
        (trial,) = replayed()
        rows = client.get(f"/api/trials/{trial['id']}/rows").json()["rows"]
        status = client.get("/api/status").json()
        assert status["rig"]["counters"]["bad_crc"] == 0
        assert status["rig"]["port"] == f"replay:{path}"
        # a recording cannot move
        assert client.post("/api/rig/move", json={"actuator": "A", "target": 10},
                           headers=daemon.auth).status_code >= 400
    assert len(rows) == len(run.rows)
    for got, want in zip(rows, run.rows, strict=True):
        assert got["trial_id"] == trial["id"]
        assert {k: v for k, v in got.items() if k != "trial_id"} == {
            k: v for k, v in want.items() if k != "trial_id"}


def test_sigkill_mid_recording_loses_at_most_the_last_chunk(tmp_path: Path) -> None:
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    spec = {**SPEC, "max_steps": 1440, "increment": 10}
    daemon = start_daemon(tmp_path, "--rig", "sim")
    try:
        client = daemon.client()
        assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 30)
        trial_id = client.post("/api/trials", json=spec, headers=daemon.auth).json()["id"]
        assert wait_until(lambda: client.get(f"/api/trials/{trial_id}").json()[
            "progress"]["done"] >= 4, 60)
        time.sleep(2.5)
        killed_ns = time.time_ns()
        daemon.proc.send_signal(signal.SIGKILL)
        daemon.proc.wait(10)
        client.close()
    finally:
        daemon.stop()
    path = tmp_path / "recordings" / f"trial-{trial_id:06d}.mcap"
    samples, rows = [], []
    with path.open("rb") as f:
        try:
            reader = NonSeekingReader(f)
            for _, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic == "/rig/sample":
                    samples.append(message.log_time)
                elif channel.topic == "/trial/row":
                    rows.append(json.loads(message.data)["row"])
        except McapError:
            pass  # the chunk being written when the process died: the one allowed loss
    assert samples and rows
    # flushed at least every second: at most the last ~1 s (+ scheduling) is missing
    assert killed_ns - max(samples) < 2_500_000_000
    from cdmsense.store.db import connect, read_rows

    conn = connect(tmp_path / "cdmsense.sqlite3", readonly=True)
    stored = {r.index: r for r in read_rows(conn, trial_id)}
    conn.close()
    for row in rows:
        assert stored[row["index"]].r_l == row["R_L"]
    recorded = {row["index"] for row in rows}
    older = {i for i, r in stored.items() if r.wall_time_s * 1e9 < killed_ns - 2_500_000_000}
    assert older and older <= recorded, "a row committed well before the kill is missing"
