"""Uncertainty and camera-free mode in the dashboard (issue 15), headless Chromium, real daemon.

Without a camera (`serve --camera none`) the depth model draws the whole shape with its
90 % band, no camera columns or panel; with the twin's camera, a switch hides the camera's
joints and the browser remembers it. ``CDMSENSE_UPDATE_DOCS=1`` refreshes
docs/img/dashboard-camera-free.png.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.async_api import Browser, Page

from cdmsense.config import Settings
from cdmsense.estimator.intervals import partner_of
from support.browser import DOCS_IMG, REPO, Console, open_dashboard, r90_cells, rest, rig_ready
from support.daemon import FAST_TWIN, PATIENT_TWIN, DaemonProcess, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SECTION_COUNTS = [round(d / Settings().mm_per_count) for d in Settings().section_depths_mm]


@pytest.fixture(scope="module")
def no_camera(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    # A 10x twin (FAST_TWIN): the bends' moves and rack slides were most of these tests' time,
    # and what they check is what the page draws, not how long the rig takes.
    with running_daemon(tmp_path_factory.mktemp("nocam"), "--rig", "sim",
                        "--camera", "none", env=FAST_TWIN) as d:
        assert wait_until(lambda: rig_ready(d), 15), d.log_text()
        yield d


def bend(daemon: DaemonProcess, steps: int, section: int) -> None:
    moved = rest(daemon, "POST", "/api/rig/move", json={"actuator": "A", "target": steps,
                                                         "wait": True, "timeout_s": 60})
    assert moved.status_code == 200, moved.text
    slid = rest(daemon, "POST", "/api/rig/slide",
                json={"side": "B", "target": SECTION_COUNTS[section - 1], "wait": True})
    assert slid.status_code == 200, slid.text


async def drawn(page: Page) -> dict[str, Any]:
    return await page.evaluate("window.cdmsense.shapeView.drawn")  # type: ignore[no-any-return]


async def test_without_a_camera_the_whole_shape_is_drawn_with_its_band(
        browser: Browser, no_camera: DaemonProcess, tmp_path: Path) -> None:
    console = Console()
    bend(no_camera, 700, 3)
    page = await open_dashboard(browser, no_camera, console)
    await page.wait_for_function(
        "window.cdmsense.shapeView.drawn.joints.filter((j) => j.style === 'estimate').length"
        " === 5 && window.cdmsense.shapeView.drawn.band !== null", timeout=15000)
    d = await drawn(page)
    # The shipped depth model's radii follow the reading (its partner, the full model, is
    # shipped beside it): each at least its rule's quantile times its floor, frame by frame.
    rule = partner_of(json.loads((REPO / "models" / "depth.json").read_text()))
    assert rule is not None
    band = d["band"]
    radii = [c["r90_mm"] for c in band["circles"]]
    # A circle of each joint's radius, at the canvas' scale, and a band as wide as the largest.
    assert [c["n"] for c in band["circles"]] == [1, 2, 3, 4, 5]
    for c, q, floor in zip(band["circles"], rule.quantile, rule.floor_mm, strict=True):
        assert c["r90_mm"] >= round(q * floor, 3) > 0
        # The frame carries r90_mm to 3 decimals (0.1144 is sent as 0.114): scale what was sent.
        assert c["radius_px"] == pytest.approx(c["r90_mm"] * band["px_per_mm"], rel=1e-3)
    assert band["max_half_width_mm"] == pytest.approx(max(radii), abs=1e-3)
    # Its extent: around every drawn joint, at least the tip's radius beyond the tip's centre.
    box = band["box"]
    tip = next(j for j in d["joints"] if j["n"] == 5)
    reach = 0.9 * band["circles"][4]["radius_px"]
    assert box["left"] <= tip["x"] - reach or box["right"] >= tip["x"] + reach
    for j in d["joints"]:
        assert box["left"] - 1 <= j["x"] <= box["right"] + 1
        assert box["top"] - 1 <= j["y"] <= box["bottom"] + 1
    assert not d["truthDrawn"]
    # The table gives each joint's interval with its unit; no camera columns, switch or panel.
    cells = await r90_cells(page)
    # As a frame sent them, two decimals: the table is refreshed a few times a second from the
    # latest frame, whose radii the readings' noise moves (they follow the reading), so each
    # is checked against its rule's least radius, not against the frame drawn above.
    assert len(cells) == 5 and all(re.fullmatch(r"± \d+\.\d\d", c) for c in cells), cells
    for c, q, floor in zip(cells, rule.quantile, rule.floor_mm, strict=True):
        assert float(c[2:]) >= round(q * floor, 2), cells
    assert "mm" in await page.locator("#joint-table thead").inner_text()
    assert "no-camera" in (await page.get_attribute("#joint-table", "class") or "")
    assert not await page.locator("#joint-table td.cam").first.is_visible()
    assert not await page.locator("#show-camera-label").is_visible()
    await page.wait_for_selector("#panel-camera", state="hidden", timeout=5000)
    assert not any("stale" in c or c.startswith("camera:") for c in d["captions"]), d["captions"]
    shots = DOCS_IMG if os.environ.get("CDMSENSE_UPDATE_DOCS") == "1" else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    shot = shots / "dashboard-camera-free.png"
    await page.locator("#panel-shape").screenshot(path=str(shot))
    assert shot.stat().st_size > 20_000
    assert console.errors == []
    bend(no_camera, 0, 1)


async def test_a_canvas_too_small_for_the_plot_draws_nothing_and_recovers(
        browser: Browser, no_camera: DaemonProcess) -> None:
    # A canvas shorter than its margins (a squeezed window, or one not laid out yet) gave a
    # negative scale: the band circles' radii went negative, arc() threw, and the throw ended
    # the view's drawing loop for good (once in CI, as the S-shape scan's page loaded).
    console = Console()
    bend(no_camera, 700, 3)
    page = await open_dashboard(browser, no_camera, console)
    band_drawn = ("window.cdmsense.shapeView.drawn.room !== false"
                  " && window.cdmsense.shapeView.drawn.band !== null"
                  " && window.cdmsense.shapeView.drawn.band.circles.length === 5")
    await page.wait_for_function(band_drawn, timeout=15000)
    await page.evaluate("document.getElementById('shape-canvas').style.maxHeight = '40px'")
    frames = await page.evaluate("window.cdmsense.frames")
    await page.wait_for_function(f"window.cdmsense.frames > {frames + 5}", timeout=5000)
    await page.wait_for_timeout(300)
    assert console.errors == []
    d = await drawn(page)
    assert d["room"] is False and d["band"] is None and d["joints"] == [], d
    assert d["boxes"]["plot"] is None, d
    # Given its room back, it draws the band again.
    await page.evaluate("document.getElementById('shape-canvas').style.maxHeight = ''")
    await page.wait_for_function(band_drawn, timeout=5000)
    assert console.errors == []
    await page.context.close()
    bend(no_camera, 0, 1)


async def test_the_camera_switch_hides_its_joints_and_is_remembered(
        browser: Browser, tmp_path_factory: pytest.TempPathFactory) -> None:
    with running_daemon(tmp_path_factory.mktemp("cam"), "--rig", "sim", "--camera", "sim",
                        "--model", str(REPO / "models" / "fast.onnx"), env=PATIENT_TWIN) as daemon:
        assert wait_until(lambda: rig_ready(daemon), 15), daemon.log_text()
        page = await open_dashboard(browser, daemon)
        await page.wait_for_function("window.cdmsense.shapeView.drawn.truthDrawn === true",
                                     timeout=30000)
        assert await page.locator("#show-camera-label").is_visible()
        assert await page.locator("#show-camera").is_checked()
        await page.click("#show-camera")
        await page.wait_for_function("window.cdmsense.shapeView.drawn.truthDrawn === false",
                                     timeout=5000)
        assert "no-camera" in (await page.get_attribute("#joint-table", "class") or "")
        assert await page.evaluate("localStorage.getItem('cdmsense.cameraJoints')") == "hidden"
        # A reload (same browser profile) keeps it hidden; the frames still carry the truth.
        await page.reload()
        await page.wait_for_function("window.cdmsense && window.cdmsense.frames > 3",
                                     timeout=15000)
        assert not await page.locator("#show-camera").is_checked()
        await page.wait_for_timeout(500)
        assert (await drawn(page))["truthDrawn"] is False
        # Waited for, not read once: a frame carries the camera's joints only while its last
        # picture is fresh, and on a loaded machine one frame may come without (a CI run).
        await page.wait_for_function("window.cdmsense.shapeView.frame.truth != null",
                                     timeout=10000)
        assert (await drawn(page))["truthDrawn"] is False
        await page.click("#show-camera")
        await page.wait_for_function("window.cdmsense.shapeView.drawn.truthDrawn === true",
                                     timeout=5000)
        assert await page.evaluate("localStorage.getItem('cdmsense.cameraJoints')") == "shown"
        await page.context.close()
