"""Text a user typed is shown as text: markup in a trial's and a campaign's label, notes and
tags (what any client with the token may store) never becomes elements of the dashboard
(the whole document is searched: the history list, its dialog, the campaign panel); and the
notes typed with a campaign are its notes in the history. End to end in Chromium."""

from __future__ import annotations

import asyncio
import time

import pytest
from playwright.async_api import Browser, expect

from support.browser import Console, open_dashboard, rest
from support.daemon import FAST_TWIN, DaemonProcess

pytestmark = [pytest.mark.browser, pytest.mark.slow]
# The module's daemon (tests/browser/conftest.py) on a 10x twin: what is checked is how text
# is shown, and the racks' slides to section 3 and back to 1 were most of the test's time.
DAEMON_ENV = FAST_TWIN

# Each would add an element with id "pwn…" (or a broken image) were it parsed as HTML.
LABEL = '<b id="pwn-label">bold</b><img src="x" id="pwn-img">'
NOTES = '</textarea><i id="pwn-notes">x</i>'
TAG = '<u id="pwn-tag">'
INJECTED = "[id^='pwn'], img[src='x']"


async def wait_state(daemon: DaemonProcess, path: str, state: str) -> None:
    deadline = time.monotonic() + 120
    while rest(daemon, "GET", path).json()["state"] != state:
        assert time.monotonic() < deadline, rest(daemon, "GET", path).text
        await asyncio.sleep(0.2)


async def test_markup_in_labels_notes_and_tags_shows_as_text(browser: Browser,
                                                             daemon: DaemonProcess) -> None:
    quick = {"direction": "positive", "max_steps": 20, "increment": 10, "settle_s": 0,
             "samples_per_step": 2, "frames_per_step": 0}
    trial = rest(daemon, "POST", "/api/trials", json={**quick, "section": 3, "label": LABEL})
    assert trial.status_code == 201, trial.text
    trial_id = trial.json()["id"]
    await wait_state(daemon, f"/api/trials/{trial_id}", "completed")
    patched = rest(daemon, "PATCH", f"/api/trials/{trial_id}", json={"notes": NOTES,
                                                                      "tags": [TAG]})
    assert patched.status_code == 200, patched.text
    campaign = rest(daemon, "POST", "/api/campaigns",
                    json={**quick, "sections": [1], "repeats": 1, "label": LABEL, "notes": NOTES})
    assert campaign.status_code == 201, campaign.text
    campaign_id = campaign.json()["id"]
    await wait_state(daemon, f"/api/campaigns/{campaign_id}", "completed")

    console = Console()
    page = await open_dashboard(browser, daemon, console)
    row = page.locator(f'#history-list tr[data-id="{trial_id}"]')
    await expect(row).to_contain_text(LABEL, timeout=15000)  # the markup, as text
    await expect(row).to_contain_text(TAG, timeout=10000)
    assert await page.locator(INJECTED).count() == 0
    await row.click()
    await page.locator("#history-dialog").wait_for(state="visible", timeout=10000)
    await expect(page.locator("#hd-title")).to_contain_text(LABEL, timeout=10000)
    assert await page.input_value("#hd-annotate textarea[name=notes]") == NOTES
    await expect(page.locator("#hd-events")).to_contain_text("annotated", timeout=10000)
    assert await page.locator(INJECTED).count() == 0
    await page.click("#hd-close")
    # The campaigns' side of the history: the notes sent with the campaign are its notes.
    await page.click("#panel-history [data-history-kind=campaigns]")
    campaign_row = page.locator(f'#history-list tr[data-id="{campaign_id}"]')
    await expect(campaign_row).to_contain_text(LABEL, timeout=10000)
    await campaign_row.click()
    await page.locator("#history-dialog").wait_for(state="visible", timeout=10000)
    await expect(page.locator("#hd-title")).to_contain_text(LABEL, timeout=10000)
    assert await page.input_value("#hd-annotate textarea[name=notes]") == NOTES
    assert await page.locator(INJECTED).count() == 0
    assert await page.evaluate("document.querySelectorAll('img').length") == \
        await page.evaluate("[...document.querySelectorAll('img')]"
                            ".filter((i) => i.getAttribute('src') !== 'x').length")
    assert console.errors == []
    await page.context.close()
