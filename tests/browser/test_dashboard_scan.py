"""The must-show of issue 15: the camera off, an S-shape scan, the whole shape with its band.

The real daemon (`serve --rig sim --camera none`) on a twin with a block beside the body
(``CDMSENSE_SIM_OBSTACLE_MM``, as the scan evaluation's S-shapes: ``sim-dataset --obstacle
30,75,9.3``); the tendon bends the CDM into the block, a scan sweeps the racks, and the
dashboard draws the fused whole shape (source ``scan``) with its 90 % band (the filter's
covariance, calibrated: ``r90_mm`` on every scan joint). ``CDMSENSE_UPDATE_DOCS=1`` refreshes
docs/img/dashboard-scan-s-shape.png.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.async_api import Browser

from support.browser import (
    DOCS_IMG,
    Console,
    drawn_frame,
    open_dashboard,
    r90_cells,
    rest,
    rig_ready,
)
from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

OBSTACLE = "[30, 75, 9.3]"  # x0, x1, y_wall (mm): the scan evaluation's S-shapes


@pytest.fixture(scope="module")
def s_shape_twin(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    # The contact solve holds the twin's loop for about a second per move on a loaded machine:
    # a twin watchdog of 60 s keeps that from tripping it (the daemon's own link is unchanged).
    env = {"CDMSENSE_SIM_OBSTACLE_MM": OBSTACLE, "CDMSENSE_SIM_WATCHDOG_S": "60"}
    with running_daemon(tmp_path_factory.mktemp("scan"), "--rig", "sim", "--camera", "none",
                        env=env, startup_timeout_s=60) as d:
        assert wait_until(lambda: rig_ready(d), 30), d.log_text()
        yield d


def turning_deg(joints: list[dict[str, Any]]) -> list[float]:
    """The heading change (deg) at the base and at each joint but the last: the sign of the
    curvature along the body (base at the origin heading +x)."""
    pts = [(0.0, 0.0)] + [(j["x"], j["y"]) for j in sorted(joints, key=lambda j: j["n"])]
    headings = [math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in itertools.pairwise(pts)]
    turns = [headings[0]] + [b - a for a, b in itertools.pairwise(headings)]
    return [math.degrees(t) for t in turns]


async def scan_until(daemon: DaemonProcess, predicate: Any, timeout_s: float) -> dict[str, Any]:
    """Poll ``GET /api/scan`` (without blocking the page's loop) until ``predicate`` holds."""
    async with httpx.AsyncClient(base_url=daemon.base_url, timeout=10) as client:
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    body: dict[str, Any] = (await client.get("/api/scan")).json()
                    if predicate(body):
                        return body
                    await asyncio.sleep(0.5)
        except TimeoutError:
            pytest.fail(f"scan: {body} after {timeout_s} s\n{daemon.log_text()[-3000:]}")


async def until_linked(daemon: DaemonProcess, method: str, path: str, body: dict[str, Any],
                       attempts: int = 4) -> httpx.Response:
    """``method path`` until it is not a 503 (the rig link lost). The twin runs on the daemon's
    event loop, and its obstacle contact solve can hold that loop for over the link's 3 s
    silence on a loaded machine: the link drops and comes back. A command that fails for that
    is sent again, at most ``attempts`` times; any other answer is returned as it is. A full
    bend into the block takes tens of seconds of that solve: the client waits 90 s."""
    def send() -> httpx.Response:
        return httpx.request(method, daemon.base_url + path, headers=daemon.auth, json=body,
                             timeout=90)

    answer = send()
    for _ in range(attempts - 1):
        if answer.status_code != 503:
            break
        async with asyncio.timeout(60):
            while not rig_ready(daemon):
                await asyncio.sleep(0.5)
        answer = send()
    return answer


async def test_an_s_shape_scan_draws_the_whole_shape_with_its_band_without_a_camera(
        browser: Browser, s_shape_twin: DaemonProcess, tmp_path: Path) -> None:
    daemon = s_shape_twin
    moved = await until_linked(daemon, "POST", "/api/rig/move",
                               {"actuator": "A", "target": 1440, "wait": True, "timeout_s": 60})
    assert moved.status_code == 200, moved.text
    started = await until_linked(daemon, "POST", "/api/scan/start", {})
    assert started.status_code == 200, started.text
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    # The sweep down the body and back up part of the way: every depth read at this bend.
    await scan_until(daemon, lambda s: s["stops_done"] >= 16, 240)
    frame, drawn = await drawn_frame(
        page, "f.scan && f.joints.length === 5"
        " && f.joints.every((j) => j.source === 'scan' && !j.stale && j.r90_mm > 0)"
        " && d.band !== null && d.band.circles.length === 5")
    joints = frame["joints"]
    assert frame["scan"]["state"] == "scanning"
    assert frame.get("truth") is None and not drawn["truthDrawn"]  # the camera is off
    # An S: the body first turns away from the block (-y), then round it (+y) to the tip.
    turns = turning_deg(joints)
    assert min(turns[:3]) < -0.5 and max(turns[2:]) > 2.0, turns
    tip = max(joints, key=lambda j: j["n"])
    assert tip["y"] > 4.0, joints
    # The band: a circle of each scan joint's radius at the canvas' scale, widest at the tip.
    band = drawn["band"]
    radii = [j["r90_mm"] for j in sorted(joints, key=lambda j: j["n"])]
    assert [c["n"] for c in band["circles"]] == [1, 2, 3, 4, 5]
    for c, r in zip(band["circles"], radii, strict=True):
        assert c["r90_mm"] == pytest.approx(r, abs=1e-3)
        assert c["radius_px"] == pytest.approx(r * band["px_per_mm"], rel=1e-3)
    # Wider at the tip than at the base; the widest mostly, not always: a radius is the
    # covariance's SD times a per-joint calibrated scale (models/scan-fusion.json: 0.95 at the
    # base down to 0.33 at the tip), widened by the profile's uneven bend, and mid-sweep a
    # middle joint can pass the tip (seen in CI: 6.95 mm at joint 3 against 6.93 at the tip).
    # The medians grow base to tip (docs/training.md, "Scan fusion").
    assert 0 < radii[0] < 5.0 and radii[4] > radii[0], radii
    assert band["max_half_width_mm"] == pytest.approx(max(radii), abs=1e-3)
    cells = await r90_cells(page)
    assert len(cells) == 5 and all(c.startswith("± ") for c in cells), cells
    shots = DOCS_IMG if os.environ.get("CDMSENSE_UPDATE_DOCS") == "1" else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    shot = shots / "dashboard-scan-s-shape.png"
    await page.locator("#panel-shape").screenshot(path=str(shot))
    assert shot.stat().st_size > 20_000
    assert console.errors == []
    await page.context.close()
    stopped = rest(daemon, "POST", "/api/scan/stop")
    assert stopped.status_code == 200, stopped.text
    await scan_until(daemon, lambda s: s["state"] == "idle", 60)
    back = await until_linked(daemon, "POST", "/api/rig/move",
                              {"actuator": "A", "target": 0, "wait": True, "timeout_s": 60})
    assert back.status_code == 200, back.text
