"""The camera in headless Chromium against the real daemon on the twin with its camera (issue
17): the enlarged view at full resolution, calibration with the form's defaults."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.async_api import Browser

from support.browser import DOCS_IMG, Console, open_dashboard, posted, rest, rig_ready
from support.daemon import PATIENT_TWIN, DaemonProcess, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    """As `make run` starts it: the twin and its camera."""
    with running_daemon(tmp_path_factory.mktemp("daemon"), "--rig", "sim",
                        "--camera", "sim", env=PATIENT_TWIN) as d:
        assert wait_until(lambda: rig_ready(d), 15), d.log_text()
        yield d


def move_a(daemon: DaemonProcess, target: int) -> None:
    """Actuator A to ``target`` steps and wait. On a starved machine the twin's firmware
    watchdog can stop a move (the host fell silent: 409 naming the watchdog, as it must);
    that move is sent again, up to three times. Any other answer fails."""
    for _ in range(3):
        answer = rest(daemon, "POST", "/api/rig/move",
                      json={"actuator": "A", "target": target, "wait": True})
        if answer.status_code == 200:
            return
        assert answer.status_code == 409 and "watchdog" in answer.text, answer.text
    raise AssertionError(f"the move to {target} steps was stopped by the watchdog 3 times")


async def test_enlarge_the_camera_at_full_resolution_and_close_it(
        browser: Browser, daemon: DaemonProcess, tmp_path: Path) -> None:
    console = Console()
    page = await open_dashboard(browser, daemon, console,
                                viewport={"width": 1600, "height": 1000})
    # Bend the CDM so the picture shows something worth enlarging.
    move_a(daemon, 1000)
    await page.wait_for_function("document.querySelector('#camera-img').naturalWidth > 0",
                                 timeout=20000)
    await page.click("#camera-enlarge")
    dialog = page.locator("#camera-dialog")
    await dialog.wait_for(state="visible")
    await page.wait_for_function("document.querySelector('#camera-big').naturalWidth === 1920",
                                 timeout=20000)
    assert await page.evaluate("document.querySelector('#camera-big').naturalHeight") == 1080
    box = await page.locator("#camera-big").bounding_box()
    assert box is not None and box["width"] > 1200  # far more than the panel's thumbnail
    thumb = await page.locator("#camera-img").bounding_box()
    assert thumb is not None and box["width"] > 3 * thumb["width"]
    assert "1920 × 1080 px" in await page.locator("#camera-big-size").inner_text()
    assert await page.locator("#estop").is_visible()  # the STOP button stays above the dialog
    await page.wait_for_timeout(800)  # a few frames of the stream
    shots = DOCS_IMG if os.environ.get("CDMSENSE_UPDATE_DOCS") == "1" else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    await page.screenshot(path=str(shots / "camera-enlarged.png"))
    assert (shots / "camera-enlarged.png").stat().st_size > 50_000
    # Freeze: a snapshot, still full resolution.
    await page.click("#camera-big-snapshot")
    await page.wait_for_function(
        "document.querySelector('#camera-big').src.includes('snapshot.jpg')"
        " && document.querySelector('#camera-big').complete"
        " && document.querySelector('#camera-big').naturalWidth === 1920")
    # Escape closes the dialog (and only that: no e-stop), and the stream it held ends.
    await page.keyboard.press("Escape")
    await dialog.wait_for(state="hidden")
    # The dialog's close event (which ends the stream) is a task queued after it hides.
    await page.wait_for_function(
        "document.querySelector('#camera-big').getAttribute('src') === null", timeout=5000)
    assert rest(daemon, "GET", "/api/status").json()["estop"]["state"] != "estopped"
    # A click on the thumbnail enlarges it too.
    await page.click("#camera-img")
    await dialog.wait_for(state="visible")
    await page.click("#camera-big-close")
    await dialog.wait_for(state="hidden")
    move_a(daemon, 0)
    assert console.errors == []


async def test_calibrate_with_the_forms_defaults_on_the_default_camera(
        browser: Browser, daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    await page.wait_for_function("document.querySelector('#camera-img').naturalWidth > 0",
                                 timeout=20000)
    sent: list[str] = []
    page.on("request", lambda r: sent.append(r.method) if r.url.endswith(
        "/api/calibration/camera/capture") else None)
    async with posted(page, "/api/calibration/camera/capture",
                                    timeout=90000) as answer:
        # A double click starts one capture (the second used to start another, refused 409
        # over the first one's progress message).
        await page.dblclick("#calib-form button[type=submit]")
    response = await answer.value
    assert sent == ["POST"], sent
    assert response.status == 200, await response.text()
    result = await response.json()
    assert result["source"] == "calibrated" and result["pattern"] == [9, 6]
    assert result["square_mm"] == 12.0 and result["rms_px"] < 0.5
    await page.wait_for_function(
        "document.querySelector('#calib-result').textContent.includes('calibrated')")
    assert await page.locator('[data-err="calib"]').inner_text() == ""
