"""The page says when the daemon is unreachable, and comes back by itself when it returns."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.async_api import Browser

from support.browser import REPO, free_port, open_dashboard, rig_ready
from support.daemon import PATIENT_TWIN, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]


async def test_daemon_restart_banner_and_reconnect(browser: Browser, tmp_path: Path) -> None:
    port = free_port()
    with running_daemon(tmp_path, "--rig", "sim", "--port", str(port),
                        env=PATIENT_TWIN) as first:
        assert wait_until(lambda: rig_ready(first), 15)
        page = await open_dashboard(browser, first)
        assert await page.locator("#banner.hidden").count() == 1
        await page.wait_for_selector("tr.active[data-model='depth']", state="attached",
                                     timeout=10000)
    # The daemon is gone: the banner says so and the stream badge counts down its retry.
    await page.wait_for_selector("#banner:not(.hidden)", timeout=10000)
    assert "unreachable" in await page.locator("#banner").inner_text()
    await page.wait_for_selector("#badge-stream.bad", timeout=10000)
    frames_down = await page.evaluate("window.cdmsense.frames")
    # The daemon comes back with another model active: no model event tells the page, whose
    # events socket was down, so its panels reload when that socket is open again.
    with running_daemon(tmp_path, "--rig", "sim", "--port", str(port),
                        "--model", str(REPO / "models" / "fast.onnx"), env=PATIENT_TWIN) as second:
        assert wait_until(lambda: rig_ready(second), 15)
        await page.wait_for_selector("tr.active[data-model='fast']", state="attached",
                                     timeout=20000)
        assert await page.evaluate("window.cdmsense.panelReloads") >= 1
        await page.wait_for_selector("#banner.hidden", state="attached", timeout=20000)
        await page.wait_for_function(f"window.cdmsense.frames > {frames_down + 10}",
                                     timeout=30000)
        await page.wait_for_selector("#badge-stream.ok", timeout=10000)
