"""A cable pulled mid-trial on a USB-powered rig, against the real daemon (``cdmsense serve``) on
the twin behind a real pseudo-terminal.

Pulled and plugged back, a USB-powered Arduino restarts from power-on: its actuator counts start
at 0 while the tendon is still pulled by 1440 steps. The daemon latches its e-stop with the cause,
the paused trial does not resume, nothing is written to the port that would move the rig (before
or after the operator's reset), and the rows captured before stay as they were. A board with its
own supply (``replug="dtr"``: only the host's opening of the port resets it, its counts kept)
resumes the trial by itself, as before.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from cdmsense import protocol as p
from cdmsense.clock import MonotonicClock
from cdmsense.sim.firmware import ReplugKind
from cdmsense.sim.pty import PtyTwin
from cdmsense.sim.service import build_pty_twin
from cdmsense.trials import TrialSpec, step_plan
from support.daemon import DaemonProcess, start_daemon
from support.polling import until
from support.twin import twin_params

# 0..1440 and back in 90-step increments (33 rows): the tendon rests at 1440 for a settle.
SPEC: dict[str, Any] = {"section": 1, "direction": "positive", "max_steps": 1440,
                        "increment": 90, "settle_s": 0.15, "samples_per_step": 2,
                        "frames_per_step": 0}
PLAN = [s.target_steps for s in step_plan(TrialSpec(**SPEC))]
# The last counts the daemon knew: A at 1440, or its MOVE back to 1350 already on the wire.
PULLED = re.compile(r"A (1350\.\.)?1440 / B 0 ")
MOTION = (p.Move, p.Slide, p.Home)
pytestmark = pytest.mark.slow  # the real daemon, end to end (about 10 s each)


class HostLines:
    """Every host message the twin's firmware is fed, from when it is armed."""

    def __init__(self, twin: PtyTwin) -> None:
        self.armed = False
        self.seen: list[p.HostMessage] = []
        self._decoder = p.LineDecoder(direction="host")
        feed = twin.driver.feed

        def spy(data: bytes) -> None:
            if self.armed:
                for item in self._decoder.feed(data):
                    if not isinstance(item, p.LineError):
                        self.seen.append(item)  # type: ignore[arg-type]
            feed(data)

        twin.driver.feed = spy  # type: ignore[method-assign]

    def motion(self) -> list[p.HostMessage]:
        return [m for m in self.seen if isinstance(m, MOTION)]


@contextlib.asynccontextmanager
async def rig_and_daemon(tmp_path: Path, replug: ReplugKind
                         ) -> AsyncIterator[tuple[PtyTwin, DaemonProcess, httpx.AsyncClient]]:
    params = twin_params(5, actuator_speed_steps_s=4000.0)
    twin = build_pty_twin(tmp_path / "rig.tty", params, MonotonicClock(), replug=replug)
    twin.open()
    task = asyncio.create_task(twin.run(), name="pty-twin")
    daemon = await asyncio.to_thread(start_daemon, tmp_path / "data", "--rig",
                                     str(tmp_path / "rig.tty"), "--camera", "none")
    try:
        async with httpx.AsyncClient(base_url=daemon.base_url, timeout=10.0) as client:
            await until(client, "/api/status", lambda s: s["rig"]["connected"], 20.0)
            yield twin, daemon, client
    finally:
        await asyncio.to_thread(daemon.stop)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def pull_the_cable_at_1440(twin: PtyTwin, client: httpx.AsyncClient,
                                 auth: dict[str, str]) -> int:
    created = await client.post("/api/trials", json=SPEC, headers=auth)
    assert created.status_code == 201, created.text
    trial_id = int(created.json()["id"])
    world = twin.driver.firmware.world
    async with asyncio.timeout(20.0):  # the tendon at 1440, settling before row 2
        while world.actuator_steps()[0] != 1440 or world.moving:
            await asyncio.sleep(0.005)
    twin.unplug()
    await until(client, f"/api/trials/{trial_id}", lambda t: t["state"] == "paused", 10.0)
    return trial_id


async def test_a_power_cycled_rig_latches_and_nothing_moves_until_after_the_reset(
        tmp_path: Path) -> None:
    async with rig_and_daemon(tmp_path, "power") as (twin, daemon, client):
        trial_id = await pull_the_cable_at_1440(twin, client, daemon.auth)
        rows_before = (await client.get(f"/api/trials/{trial_id}/rows")).json()["rows"]
        spy = HostLines(twin)
        spy.armed = True
        twin.replug()  # power-on: counts at 0, the tendon still pulled by 1440
        status = await until(client, "/api/status", lambda s: s["estop"]["latched"], 10.0)
        estop = status["estop"]
        assert estop["source"] == "restart", estop
        assert PULLED.search(estop["detail"]), estop["detail"]
        assert "slacken them by hand" in estop["detail"]
        trial = await until(client, f"/api/trials/{trial_id}",
                            lambda t: t["state"] == "aborted", 10.0)
        assert trial["reason"].startswith("e-stop") and "restart" in trial["reason"]
        assert "no homing" in trial["reason"]
        await asyncio.sleep(1.0)  # a resume by itself, were there one, would have moved by now
        assert spy.motion() == [] and twin.driver.firmware.actuator_counts() == (0, 0)
        rows = (await client.get(f"/api/trials/{trial_id}/rows")).json()["rows"]
        assert rows == rows_before and len(rows) >= 14
        assert [r["index"] for r in rows] == list(range(len(rows)))
        assert [r["commanded_steps"] for r in rows] == PLAN[:len(rows)]
        # A motion command is refused with the cause; the operator's reset moves nothing.
        move = await client.post("/api/rig/move", json={"actuator": "A", "target": 1440},
                                 headers=daemon.auth)
        assert move.status_code == 409 and "restart" in move.json()["detail"]
        reset = await client.post("/api/rig/reset", headers=daemon.auth)
        assert reset.status_code == 200
        await asyncio.sleep(1.0)
        assert spy.motion() == []
        assert twin.driver.firmware.world.actuator_steps()[0] == 1440  # slackened by nobody
        metrics = (await client.get("/metrics")).text
        assert 'cdmsense_estop_engaged_total{source="restart"} 1.0' in metrics
        # The power-on banner goes out as the new pty appears, before the daemon opens it, and
        # opening the port discards it: the latch comes from the first sample's counts (unless
        # the daemon opened the port within the microseconds before the banner went out).
        assert "cdmsense_rig_resets_counts_restarted_total" in metrics
        assert "cdmsense_rig_resets_counts_kept_total" in metrics
        assert ("changed across a restart or reconnect" in estop["detail"]
                or "from power-on (POR)" in estop["detail"]), estop["detail"]
        assert (await client.get(f"/api/trials/{trial_id}")).json()["state"] == "aborted"


async def test_a_board_with_its_own_supply_keeps_its_counts_and_the_trial_resumes(
        tmp_path: Path) -> None:
    async with rig_and_daemon(tmp_path, "dtr") as (twin, daemon, client):
        trial_id = await pull_the_cable_at_1440(twin, client, daemon.auth)
        twin.replug()  # the host's open resets it (EXT_KEPT): the counts carry on
        trial = await until(client, f"/api/trials/{trial_id}",
                            lambda t: t["state"] == "completed", 20.0)
        assert trial["state"] == "completed", trial
        rows = (await client.get(f"/api/trials/{trial_id}/rows")).json()["rows"]
        assert [r["commanded_steps"] for r in rows] == PLAN
        status = (await client.get("/api/status")).json()
        assert not status["estop"]["latched"] and status["rig"]["counters"]["reconnects"] >= 1
