"""The replay timeline in the dashboard: shown on a replay, and it pauses, seeks and speeds."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.async_api import Browser

from support.browser import open_dashboard
from support.daemon import PATIENT_TWIN, DaemonProcess, running_daemon, wait_until
from support.recordings import write_recording

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def replay_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("replay")
    recording = write_recording(tmp / "bend.mcap", seconds=60.0)
    with running_daemon(tmp / "data", "--rig", f"replay:{recording}") as daemon:
        yield daemon


def _replay(daemon: DaemonProcess) -> dict[str, object]:
    return dict(httpx.get(daemon.base_url + "/api/replay", timeout=10).json())


async def test_timeline_pauses_seeks_and_changes_speed(browser: Browser,
                                                       replay_daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, replay_daemon)
    bar = page.locator("#replay-bar")
    await bar.wait_for(state="visible", timeout=10000)
    await page.locator("#replay-play").click()
    assert wait_until(lambda: _replay(replay_daemon)["paused"] is True, 5)
    await page.locator("#replay-speed").select_option("4")
    assert wait_until(lambda: _replay(replay_daemon)["speed"] == 4, 5)
    await page.locator("#replay-seek").fill("30")  # fires input and change
    assert wait_until(lambda: abs(float(str(_replay(replay_daemon)["position_s"])) - 30) < 0.5,
                      5)
    await page.locator("#replay-play").click()
    assert wait_until(lambda: float(str(_replay(replay_daemon)["position_s"])) > 31, 5)
    assert "60.0 s" in (await page.locator("#replay-pos").inner_text())


async def test_live_rig_has_no_timeline(browser: Browser, tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim", env=PATIENT_TWIN) as daemon:
        page = await open_dashboard(browser, daemon)
        await page.wait_for_timeout(500)
        assert not await page.locator("#replay-bar").is_visible()
