"""Trials from the dashboard: the form, progress to 100 %, rows, pause/resume/abort, screenshot."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from playwright.async_api import Browser, Page, expect

from support.browser import DOCS_IMG, answers_held_back, open_dashboard, posted, rest
from support.daemon import DaemonProcess, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]


async def fill_trial(page: Page, *, max_steps: int, settle_s: float = 0.0, label: str = "") -> None:
    form = "#trial-form"
    await page.select_option(f"{form} select[name=section]", "3")
    await page.select_option(f"{form} select[name=direction]", "positive")
    await page.fill(f"{form} input[name=max_steps]", str(max_steps))
    await page.fill(f"{form} input[name=increment]", "10")
    await page.fill(f"{form} input[name=settle_s]", str(settle_s))
    await page.fill(f"{form} input[name=samples_per_step]", "2")
    await page.fill(f"{form} input[name=frames_per_step]", "0")
    await page.fill(f"{form} input[name=label]", label)


async def start_trial(page: Page) -> int:
    async with posted(page, "/api/trials") as answer:
        await page.click("#trial-start")
    response = await answer.value
    assert response.status == 201, await response.text()
    trial_id: int = (await response.json())["id"]
    return trial_id


async def test_short_trial_reaches_100_percent_and_its_rows_appear(
        browser: Browser, daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    await fill_trial(page, max_steps=20, label="browser short")
    trial_id = await start_trial(page)
    await page.wait_for_function(
        "document.querySelector('#trial-progress-text').textContent.includes('100%')",
        timeout=60000)
    await page.wait_for_selector("#trial-state.completed", timeout=30000)
    assert await page.locator("#rows-table tbody tr").count() == 5  # 0,10,20 then 10,0
    csv = page.locator("#trial-csv-paper")
    assert await csv.get_attribute("href") == f"/api/trials/{trial_id}/csv?layout=paper"
    assert "disabled" not in (await csv.get_attribute("class") or "")
    url = f"{daemon.base_url}/api/trials/{trial_id}/csv?layout=paper"
    text = await (await page.request.get(url)).text()
    assert text.splitlines()[0].startswith("E_L,E_R,R_L,R_R,x1,y1")


async def test_pause_resume_abort_and_the_screenshot(browser: Browser, daemon: DaemonProcess,
                                                     tmp_path: Path) -> None:
    page = await open_dashboard(browser, daemon, viewport={"width": 1600, "height": 1200})
    await fill_trial(page, max_steps=400, settle_s=0.05, label="paper protocol, section 3")
    trial_id = await start_trial(page)
    await page.wait_for_selector("#trial-state.running", timeout=30000)
    await page.wait_for_function("document.querySelectorAll('#rows-table tbody tr').length >= 12",
                                 timeout=60000)
    await page.wait_for_selector("#toast.hidden", state="attached", timeout=10000)
    # The README's screenshot is refreshed only on request (CDMSENSE_UPDATE_DOCS=1), so a
    # plain test run leaves the work tree clean; otherwise it goes to a temporary folder.
    shots = DOCS_IMG if os.environ.get("CDMSENSE_UPDATE_DOCS") == "1" else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    await page.screenshot(path=str(shots / "dashboard.png"), full_page=True)
    assert (shots / "dashboard.png").stat().st_size > 50_000
    await page.click("#trial-pause")
    await page.wait_for_selector("#trial-state.paused", timeout=30000)
    rows_paused = await page.locator("#rows-table tbody tr").count()
    await page.wait_for_timeout(1500)
    assert await page.locator("#rows-table tbody tr").count() <= rows_paused + 1
    await page.click("#trial-resume")
    await page.wait_for_selector("#trial-state.running", timeout=30000)
    await page.click("#trial-abort")
    await page.wait_for_selector("#trial-state.aborted", timeout=60000)
    state = rest(daemon, "GET", f"/api/trials/{trial_id}").json()
    assert state["state"] == "aborted" and state["reason"]


async def test_rows_committed_while_the_table_loads_are_not_lost(
        browser: Browser, daemon: DaemonProcess) -> None:
    """A page opened on a running trial loads its rows (GET …/rows); rows committed after the
    daemon read that list come as events before its answer does. They were dropped, so the
    table missed rows for good. The answers (the rows, the trial) are held back here to open
    that window."""
    created = rest(daemon, "POST", "/api/trials", json={
        "section": 3, "direction": "positive", "max_steps": 100, "increment": 10,
        "settle_s": 0, "samples_per_step": 2, "frames_per_step": 0, "label": "rows race"})
    assert created.status_code == 201, created.text
    trial_id = created.json()["id"]
    assert wait_until(lambda: len(rest(daemon, "GET", f"/api/trials/{trial_id}/rows")
                                  .json()["rows"]) >= 2, 60)

    context = await answers_held_back(browser, re.compile(r"/api/trials/\d+(/rows)?(\?.*)?$"), 1.5)
    page = await context.new_page()
    await page.goto(f"{daemon.base_url}/?token={daemon.token}")
    await page.wait_for_selector("#trial-state.completed", timeout=60000)
    rows = rest(daemon, "GET", f"/api/trials/{trial_id}/rows").json()["rows"]
    assert len(rows) == 21  # 0..100 by 10, then back to 0
    await expect(page.locator("#rows-table tbody tr")).to_have_count(21, timeout=5000)
    shown = [int(t) for t in await page.locator("#rows-table tbody tr td:first-child")
             .all_inner_texts()]
    assert shown == [r["index"] for r in rows]
    await expect(page.locator("#rows-count")).to_have_text(f"trial {trial_id} · 21 rows")
    await context.unroute_all(behavior="wait")
    await context.close()
