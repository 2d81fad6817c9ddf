"""The latched e-stop through the real daemon and the real firmware (simavr), in real time.

The daemon (``cdmsense serve``) opens the SIL rig's pty as it would a Mega's port; the firmware
(slide build) runs on simavr coupled to the twin. Motion is what the firmware does: step pulses
counted by the harness. An e-stop during trial 1 of a queue of 3 must leave 10 s of simulated
time without a single pulse (no homing, trials 2 and 3 held); a reset must not move anything
either; only an explicit resume does. Then the rig's own e-stop contact latches the daemon too.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import DaemonProcess, running_daemon
from support.firmware_sil import SilRig, TwinPhysics

pytestmark = [pytest.mark.slow, pytest.mark.serial]

BASE = {"section": 1, "direction": "positive", "increment": 10, "settle_s": 0.05,
        "samples_per_step": 2, "frames_per_step": 0}


@pytest.fixture
def sil(firmware_built: None) -> Iterator[SilRig]:
    with SilRig("stepdir-slide", TwinPhysics(slide=True, counts_per_rack_step=20)) as rig:
        yield rig


@pytest.fixture
def daemon(tmp_path: Path, sil: SilRig) -> Iterator[DaemonProcess]:
    with running_daemon(tmp_path / "data", "--rig", sil.pty_path, "--camera", "none") as d:
        yield d


def get(client: httpx.Client, path: str) -> Any:
    return client.get(path).json()


def wait(predicate: Any, timeout_s: float, what: str, daemon: DaemonProcess) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out: {what}\n{daemon.log_text()[-3000:]}"
        time.sleep(0.1)


def no_pulses_for(rig: SilRig, sim_s: float) -> None:
    """Not one step pulse on any channel for ``sim_s`` seconds of simulated time."""
    before = len(rig.pulses())
    steps = rig.steps()
    rig.wait_sim_time(rig.sim_time_s + sim_s, timeout_s=sim_s * 4 + 10)
    assert len(rig.pulses()) == before, rig.pulses()[before:][:10]
    assert rig.steps() == steps


def test_estop_during_trial_1_of_3_through_the_sil_firmware(
        daemon: DaemonProcess, sil: SilRig) -> None:
    with daemon.client() as client:
        wait(lambda: get(client, "/api/status")["rig"]["connected"], 15, "the link", daemon)
        ids = []
        for max_steps in (300, 40, 40):
            created = client.post("/api/trials", json={**BASE, "max_steps": max_steps},
                                  headers=daemon.auth)
            assert created.status_code == 201, created.text
            ids.append(created.json()["id"])
        first, second, third = ids
        wait(lambda: get(client, f"/api/trials/{first}")["progress"]["done"] >= 3, 60,
             "trial 1 under way", daemon)

        assert client.post("/api/rig/stop").status_code == 200  # no token
        wait(lambda: get(client, f"/api/trials/{first}")["state"] == "aborted", 10,
             "trial 1 aborted", daemon)
        at_stop = sil.steps()
        assert at_stop["A"] > 0  # stopped mid-bend, and left there
        no_pulses_for(sil, 10.0)
        for held in (second, third):
            trial = get(client, f"/api/trials/{held}")
            assert trial["state"] == "paused" and "e-stop" in trial["reason"], trial
        estop = get(client, "/api/status")["estop"]
        assert estop["state"] == "estopped" and estop["source"] == "rest"
        refused = client.post("/api/rig/move", json={"actuator": "A", "target": 0},
                              headers=daemon.auth)
        assert refused.status_code == 409 and "e-stop" in refused.json()["detail"]

        assert client.post("/api/rig/reset", headers=daemon.auth).status_code == 200
        no_pulses_for(sil, 3.0)
        assert sil.steps() == at_stop
        assert [get(client, f"/api/trials/{t}")["state"] for t in (second, third)] == [
            "paused", "paused"]

        # The explicit start: trial 2 runs through the firmware; trial 3 stays held.
        assert client.post(f"/api/trials/{second}/resume", headers=daemon.auth
                           ).status_code == 200
        wait(lambda: get(client, f"/api/trials/{second}")["state"] not in ("queued", "running"),
             90, "trial 2 to end", daemon)
        assert get(client, f"/api/trials/{second}")["state"] == "completed"
        assert len(sil.pulses()) > 0 and sil.steps()["A"] == 0
        assert get(client, f"/api/trials/{third}")["state"] == "paused"

        # The rig's own e-stop contact: the firmware says EVT ESTOP,input; the daemon latches.
        sil.set_estop_input(True)
        wait(lambda: get(client, "/api/status")["estop"]["state"] == "estopped", 5,
             "the latch from the rig's button", daemon)
        estop = get(client, "/api/status")["estop"]
        assert estop["source"] == "firmware" and "ESTOP input" in estop["detail"], estop
        sil.set_estop_input(False)
        assert client.post("/api/rig/move", json={"actuator": "B", "target": 10},
                           headers=daemon.auth).status_code == 409
        no_pulses_for(sil, 1.0)
        assert client.post("/api/rig/reset", headers=daemon.auth).status_code == 200
        moved = client.post("/api/rig/move", json={"actuator": "B", "target": 10, "wait": True},
                            headers=daemon.auth)
        assert moved.status_code == 200, moved.text
        assert sil.steps()["B"] == 10
