"""A whole short trial through the real daemon (``cdmsense serve``) on the firmware in the loop.

The daemon opens the SIL rig's pty as it would a Mega's USB port; the firmware (slide build) runs
on simavr, coupled to the twin: the daemon's SLIDE moves the twin's racks through the firmware's
rack steppers, its MOVEs bend the twin's CDM step by step, and its rows carry what the firmware
measured of the twin. Until ``cdmsense serve`` wires in its trial manager (POST /api/trials
answers 503), the test skips after checking the daemon's link to the firmware.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from support.daemon import DaemonProcess, running_daemon
from support.firmware_sil import SilRig, TwinPhysics

pytestmark = pytest.mark.serial

SECTION = 1
SPEC = {
    "section": SECTION,
    "direction": "positive",
    "max_steps": 40,
    "increment": 10,
    "settle_s": 0.05,
    "samples_per_step": 2,
    "frames_per_step": 0,
    "label": "sil",
}


@pytest.fixture
def sil_rig_slide_pty(firmware_built: None) -> Iterator[tuple[SilRig, str]]:
    # 20 counts per rack step (0.4 mm at 0.02 mm/count) keeps the slide to section 1 short.
    with SilRig("stepdir-slide", TwinPhysics(slide=True, counts_per_rack_step=20)) as rig:
        yield rig, rig.pty_path


@pytest.fixture
def daemon(tmp_path: Path, sil_rig_slide_pty: tuple[SilRig, str]) -> Iterator[DaemonProcess]:
    _, pty = sil_rig_slide_pty
    with running_daemon(tmp_path / "data", "--rig", pty, "--camera", "none") as daemon:
        yield daemon


def rig_status(client: httpx.Client) -> dict:  # type: ignore[type-arg]
    return client.get("/api/status").json()["rig"]  # type: ignore[no-any-return]


@pytest.mark.slow
def test_a_short_trial_runs_to_completion_on_the_sil_firmware(
    daemon: DaemonProcess, sil_rig_slide_pty: tuple[SilRig, str]
) -> None:
    rig, _ = sil_rig_slide_pty
    with daemon.client() as client:
        deadline = time.monotonic() + 15
        while not rig_status(client).get("connected"):
            assert time.monotonic() < deadline, daemon.log_text()[-3000:]
            time.sleep(0.1)
        hello = rig_status(client)["hello"]
        assert (hello["name"], hello["protocol"], hello["caps"]) == (
            "cdm_rig", 1, ["slide", "home", "arm"])

        created = client.post("/api/trials", json=SPEC, headers=daemon.auth)
        assert created.status_code == 201, created.text
        trial_id = created.json()["id"]
        deadline = time.monotonic() + 60
        while True:
            trial = client.get(f"/api/trials/{trial_id}").json()
            if trial["state"] not in ("queued", "running"):
                break
            assert time.monotonic() < deadline, (trial, daemon.log_text()[-3000:])
            time.sleep(0.2)
        assert trial["state"] == "completed", (trial, daemon.log_text()[-3000:])
        rows = client.get(f"/api/trials/{trial_id}/rows").json()
        rows = rows["rows"] if isinstance(rows, dict) else rows
        assert len(rows) == 9  # 0, 10, .., 40 and back 30, .., 0
        counters = rig_status(client)["counters"]
        assert counters["bad_crc"] == 0 and counters["unparseable"] == 0

    # The firmware really moved the twin: the tendon went to 40 and back, the racks slid in.
    steps = rig.steps()
    assert steps["A"] == 0 and steps["B"] == 0
    assert max(n for _, ch, n in _running(rig.pulses(), "A")) == 40
    assert steps["L"] > 0 and steps["R"] > 0


def _running(pulses: list[tuple[int, str, int]], channel: str) -> list[tuple[int, str, int]]:
    """The pulses of one channel with the running position in place of the direction."""
    pos, out = 0, []
    for cycle, ch, d in pulses:
        if ch == channel:
            pos += d
            out.append((cycle, ch, pos))
    return out
