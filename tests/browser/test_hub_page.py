"""The hub's page in Chromium, under its own CSP: two rigs on a real nats-server; a campaign
started from the form, a rig e-stopped with its STOP button, an archive downloaded."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.async_api import Browser, expect

from support.browser import Console
from support.daemon import DaemonProcess, wait_until
from support.lab import start_hub, start_rig
from support.nats_server import NatsServer, running_nats

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory
        ) -> Iterator[tuple[NatsServer, dict[str, DaemonProcess], DaemonProcess]]:
    root = tmp_path_factory.mktemp("hub-page")
    with running_nats(root / "nats") as server:
        hub = start_hub(root / "hub", server.url)
        rigs: dict[str, DaemonProcess] = {}
        try:
            for rig in ("rig-a", "rig-b"):
                rigs[rig] = start_rig(root / rig, server.url, rig)
            for daemon in rigs.values():
                assert wait_until(lambda d=daemon: httpx.get(
                    d.base_url + "/api/status").json()["rig"]["connected"], 20)
            yield server, rigs, hub
        finally:
            for daemon in rigs.values():
                daemon.stop()
            hub.stop()


async def test_the_hub_page_runs_the_lab(
        browser: Browser, tmp_path: Path,
        lab: tuple[NatsServer, dict[str, DaemonProcess], DaemonProcess]) -> None:
    _, rigs, hub = lab
    console = Console()
    context = await browser.new_context(accept_downloads=True)  # the page's own CSP applies
    page = await context.new_page()
    console.attach(page)
    await page.goto(f"{hub.base_url}/?token={hub.token}")
    for rig in rigs:
        await expect(page.locator(f'tr[data-rig="{rig}"] .presence')).to_have_text(
            "live", timeout=15000)

    # A campaign from the form.
    await page.select_option("#f-rig", "rig-a")
    for selector, value in (("#f-sections", "1"), ("#f-repeats", "1"), ("#f-max", "20"),
                            ("#f-settle", "0.05"), ("#f-label", "from the page")):
        await page.fill(selector, value)
    await page.select_option("#f-direction", "positive")
    await page.click("#f-start")
    await expect(page.locator("#f-msg")).to_contain_text("queued on rig-a", timeout=10000)
    campaign = page.locator('tr[data-rig="rig-a"] td[data-kind="campaign"]')
    await expect(campaign).to_contain_text("completed", timeout=60000)

    # STOP on the other rig: latched there, shown here.
    await page.click('tr[data-rig="rig-b"] button.stop')
    await expect(page.locator('tr[data-rig="rig-b"] .state')).to_have_text(
        "estopped", timeout=10000)
    async with httpx.AsyncClient(timeout=20) as client:
        latch = (await client.get(rigs["rig-b"].base_url + "/api/status")).json()["estop"]
        other = (await client.get(rigs["rig-a"].base_url + "/api/status")).json()["estop"]
    assert latch["latched"] is True and latch["source"] == "nats"
    assert latch["via"] == "hub-button" and other["latched"] is False
    await page.click('tr[data-rig="rig-b"] button.reset')
    await expect(page.locator('tr[data-rig="rig-b"] .state')).not_to_have_text(
        "estopped", timeout=10000)

    # The campaign's archive, downloaded from the page, is the rig's own.
    link = page.locator('#archive-rows tr:has-text("rig-a") a')
    await expect(link).to_have_count(1, timeout=20000)
    async with page.expect_download() as info:
        await link.click()
    download = await info.value
    saved = tmp_path / "archive.zip"
    await download.save_as(saved)
    async with httpx.AsyncClient(timeout=20) as client:
        own = await client.get(rigs["rig-a"].base_url + "/api/campaigns/1/archive")
    assert saved.read_bytes() == own.content
    assert not console.errors, console.errors
    await context.close()


async def test_a_double_click_on_start_queues_one_campaign(
        browser: Browser, lab: tuple[NatsServer, dict[str, DaemonProcess], DaemonProcess]
        ) -> None:
    # The form had no guard: a double click sent the campaign twice, and two were queued.
    _, rigs, hub = lab
    rig = rigs["rig-a"]
    async with httpx.AsyncClient(timeout=10) as client:
        before = len((await client.get(rig.base_url + "/api/campaigns")).json())
    console = Console()
    context = await browser.new_context()
    page = await context.new_page()
    console.attach(page)
    await page.goto(f"{hub.base_url}/?token={hub.token}")
    await expect(page.locator('tr[data-rig="rig-a"] .presence')).to_have_text(
        "live", timeout=15000)
    await page.select_option("#f-rig", "rig-a")
    for selector, value in (("#f-sections", "1"), ("#f-repeats", "1"), ("#f-max", "20"),
                            ("#f-settle", "0.05"), ("#f-label", "double click")):
        await page.fill(selector, value)
    await page.select_option("#f-direction", "positive")
    await page.dblclick("#f-start")
    await expect(page.locator("#f-msg")).to_contain_text("queued on rig-a", timeout=10000)
    await page.wait_for_timeout(1500)  # a second campaign, had one been sent, is in by now
    async with httpx.AsyncClient(timeout=10) as client:
        after = (await client.get(rig.base_url + "/api/campaigns")).json()
    assert len(after) == before + 1, [(c["id"], c["label"]) for c in after]
    await expect(page.locator("#f-start")).to_be_enabled()
    # The network gone and back: the banner says the hub does not answer, and goes again (it
    # stayed up for good, over a page that was working again).
    await context.set_offline(True)
    await expect(page.locator("#banner")).to_contain_text("does not answer", timeout=10000)
    await context.set_offline(False)
    await expect(page.locator("#banner")).to_be_hidden(timeout=10000)
    # A phone-sized window: the tables scroll inside their panels, the page not sideways.
    await page.set_viewport_size({"width": 320, "height": 480})
    await page.wait_for_timeout(300)
    assert await page.evaluate("document.documentElement.scrollWidth") <= 320
    assert not [e for e in console.errors if "ERR_INTERNET_DISCONNECTED" not in e], console.errors
    await context.close()
