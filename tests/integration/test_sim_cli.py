"""The twin's command lines as a user runs them: ``sim-dataset --direct``, ``sim-dataset
--ground-truth camera`` and ``sim-rig --profile`` (tiny campaigns, sped up)."""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from click.testing import CliRunner

from cdmsense import protocol as p
from cdmsense.cli import main
from cdmsense.sim.params import TwinParams
from cdmsense.sim.rfs import divider_adc
from cdmsense.sim.units import RigUnits
from support.daemon import wait_until

# One section, the loop to 40 steps and back in both directions: 18 rows a trial.
TINY = ["--sections", "2", "--repeats", "1", "--max-steps", "40", "--increment", "10",
        "--settle-s", "0.1", "--samples-per-step", "2", "--frames-per-step", "1"]
TINY_ROWS = 18


def _sim_dataset(out: Path, *args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, ["sim-dataset", "--out", str(out), *args])
    return result.exit_code, result.output


def _paper_rows(out: Path) -> list[list[str]]:
    (path,) = sorted((out / "paper").glob("*.csv"))
    return list(csv.reader(io.StringIO(path.read_text())))


def test_sim_dataset_direct_is_repeatable_and_says_what_it_did(tmp_path: Path) -> None:
    code, output = _sim_dataset(tmp_path / "a", "--direct", "--seed", "5", *TINY)
    assert code == 0, output
    archive = tmp_path / "a" / "cdmsense-dataset-seed5.zip"
    assert archive.is_file() and f"wrote {archive}" in output
    assert "profile realistic" in output and "directly on the world" in output
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert manifest["source"] == "twin_data" and manifest["total_rows"] == TINY_ROWS
    params = manifest["twin"]["params"]
    assert params["seed"] == 5 and params["rfs_model"] == "strain"  # the realistic profile
    assert params["rig_seed"] == 1
    rows = _paper_rows(tmp_path / "a")
    assert rows[0] == ["E_L", "E_R", "R_L", "R_R", *(f"{a}{k}" for k in range(1, 6)
                                                     for a in "xy")]
    assert len(rows) == TINY_ROWS + 1 and all(cell != "" for row in rows[1:] for cell in row)
    # Sensors at section 2: the encoders read its depth (37.3 mm), joint 2 sits there.
    depth = TwinParams().marker_arc_mm(2)
    assert all(abs((float(r[0]) + float(r[1])) / 2 - depth) < 1.5 for r in rows[1:])

    # Byte-for-byte repeatable; another seed is another campaign; an option reaches the twin.
    assert _sim_dataset(tmp_path / "b", "--direct", "--seed", "5", *TINY)[0] == 0
    digest = hashlib.sha256(archive.read_bytes()).hexdigest()
    assert hashlib.sha256(
        (tmp_path / "b" / "cdmsense-dataset-seed5.zip").read_bytes()).hexdigest() == digest
    code, output = _sim_dataset(tmp_path / "c", "--direct", "--seed", "6", "--distal-gain",
                                "0.5", "--profile", "clean", *TINY)
    assert code == 0, output
    other = json.loads((tmp_path / "c" / "manifest.json").read_text())["twin"]["params"]
    assert other["distal_gain"] == 0.5 and other["rfs_model"] == "angle" and other["seed"] == 6
    assert _paper_rows(tmp_path / "c")[1:] != rows[1:]


def test_sim_dataset_direct_refuses_what_it_cannot_do(tmp_path: Path) -> None:
    code, output = _sim_dataset(tmp_path / "a", "--direct", "--ground-truth", "camera", *TINY)
    assert code == 2 and "--direct records world truth only" in output
    code, output = _sim_dataset(tmp_path / "b", "--direct", "--obstacle", "1,2", *TINY)
    assert code == 2 and "--obstacle" in output and "3 comma-separated numbers" in output
    code, output = _sim_dataset(tmp_path / "c", "--direct", "--sections", "9")
    assert code == 2 and "invalid campaign" in output
    assert not (tmp_path / "a").exists() or not list((tmp_path / "a").glob("*.zip"))


def test_sim_dataset_held_by_the_watchdog_exits_1_with_the_reason(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The twin's watchdog shortened below the host's pings (0.3 s against 0.5 s at x1): the
    campaign is held, and the command says so and exits 1 instead of waiting for ever."""
    profile = TwinParams.profile

    def short_watchdog(name: str, seed: int = 0, **overrides: object) -> TwinParams:
        return profile(name, seed, **{**overrides, "watchdog_s": 0.3})

    monkeypatch.setattr(TwinParams, "profile", short_watchdog)
    started = time.monotonic()
    code, output = _sim_dataset(tmp_path / "held", "--profile", "clean", "--time-scale", "1",
                                *TINY)
    assert time.monotonic() - started < 60
    assert code == 1, output
    assert "Error: campaign 1 was held by the e-stop (watchdog" in output, output
    assert "no operator to resume it" in output
    assert not list((tmp_path / "held").glob("*.zip"))


@pytest.mark.slow
def test_sim_dataset_camera_truth_labels_the_rendered_frames(tmp_path: Path) -> None:
    """Every row's joints come from 1080p frames through the marker pipeline: all present, in
    order along the body, one marker spacing apart, and where the body is when straight."""
    out = tmp_path / "cam"
    code, output = _sim_dataset(out, "--ground-truth", "camera", "--seed", "3", "--sections",
                                "5", "--repeats", "1", "--max-steps", "600", "--increment",
                                "100", "--settle-s", "0.1", "--samples-per-step", "2",
                                "--frames-per-step", "1", "--direction", "positive")
    assert code == 0, output
    assert "ground truth from camera" in output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["identity"]["ground_truth"] == "camera"
    assert manifest["calibration"]["source"].startswith("twin renderer")
    rows = _paper_rows(out)[1:]
    assert len(rows) == 13  # 0, 100, .., 600, .., 0 steps
    geometry = TwinParams()
    spacing = geometry.marker_arc_mm(2) - geometry.marker_arc_mm(1)  # 19.6 mm along the body
    bent_y = []
    for row in rows:
        joints = [(float(row[4 + 2 * k]), float(row[5 + 2 * k])) for k in range(5)]
        gaps = [math.dist(a, b) for a, b in itertools.pairwise(joints)]
        assert all(abs(g - spacing) < 1.0 for g in gaps), gaps  # one marker apart, in order
        bent_y.append(joints[4][1])
    for row in (rows[0], rows[-1]):  # straight at 0 steps, before and after the loop
        straight = [(float(row[4 + 2 * k]), float(row[5 + 2 * k])) for k in range(5)]
        for k, (x, y) in enumerate(straight, start=1):
            assert abs(x - geometry.marker_arc_mm(k)) < 1.0 and abs(y) < 1.0, (k, x, y)
    # Each row's frame is of that row's pose, not the one before (a frame rendered from the
    # scene before the move, stamped when its rendering ended, used to pass as after it).
    assert bent_y[1] > 2.0  # 100 steps: already bent
    assert bent_y[6] > 15.0  # at 600 steps the tip is bent far to +y (about 40° at the tip)
    assert all(b > a for a, b in itertools.pairwise(bent_y[:7])), bent_y


def _straight_adc(link: Path, profile: str) -> tuple[float, float]:
    """Start ``sim-rig --profile`` on ``link``, read its samples for a second, stop it."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    twin = subprocess.Popen([sys.executable, "-m", "cdmsense.cli", "sim-rig", "--link",
                             str(link), "--profile", profile, "--seed", "4"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        assert wait_until(link.exists, 15), f"sim-rig --profile {profile} made no link"
        ser = serial.Serial(str(link), 115200, timeout=0.05)
        try:
            ser.write(p.encode(p.HelloRequest()))
            decoder = p.LineDecoder(direction="device")
            samples: list[p.Sample] = []
            deadline = time.monotonic() + 20
            while len(samples) < 12 and time.monotonic() < deadline:
                samples += [m for m in decoder.feed(ser.read(4096)) if isinstance(m, p.Sample)]
        finally:
            ser.close()
        assert len(samples) >= 12, f"only {len(samples)} samples from sim-rig"
        return (sum(s.rl for s in samples) / len(samples),
                sum(s.rr for s in samples) / len(samples))
    finally:
        twin.terminate()
        twin.communicate(timeout=15)


def test_sim_rig_profile_chooses_the_twin_behind_the_link(tmp_path: Path) -> None:
    """The straight sensors read their own unit's flat resistance: 10 kΩ on the clean twin,
    the realistic rig's drawn units (7..13 kΩ) on the default profile."""
    readings = {}
    for profile in ("clean", "realistic"):
        params = TwinParams.profile(profile, 4)
        units = RigUnits.of(params)
        expected = [divider_adc(units.rfs[s].flat_ohm, params) for s in ("L", "R")]
        got = _straight_adc(tmp_path / f"{profile}.tty", profile)
        assert all(abs(g - e) < 3.0 for g, e in zip(got, expected, strict=True)), (
            profile, got, expected)
        readings[profile] = got
    assert max(abs(a - b) for a, b in zip(readings["clean"], readings["realistic"],
                                          strict=True)) > 10.0

    bad = subprocess.run([sys.executable, "-m", "cdmsense.cli", "sim-rig", "--link",
                          str(tmp_path / "x.tty"), "--profile", "shiny"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "'shiny' is not one of" in bad.stderr
    assert not (tmp_path / "x.tty").exists()
