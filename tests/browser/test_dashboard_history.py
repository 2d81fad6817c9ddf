"""The history browser and the signals' past, end to end through the real daemon in Chromium:
an old trial opened, annotated and still annotated after a reload; a reload (and a second
browser) showing signals from before it opened; zoom, freeze and the choice of signals."""

from __future__ import annotations

import asyncio
import os
import re
import time
from pathlib import Path
from typing import Any

import pytest
from playwright.async_api import Browser, expect

from support.browser import DOCS_IMG, Console, answers_held_back, open_dashboard, rest, status
from support.daemon import FAST_TWIN, DaemonProcess

# A 10x twin (FAST_TWIN): the finished trials behind the list were most of the wait; what is
# checked is the list, the dialog and what the store keeps, not the rig's pace.
DAEMON_ENV = FAST_TWIN

pytestmark = [pytest.mark.browser, pytest.mark.slow]

QUICK: dict[str, Any] = {"direction": "positive", "max_steps": 20, "increment": 10,
                         "settle_s": 0, "samples_per_step": 2, "frames_per_step": 0}


async def finished_trial(daemon: DaemonProcess, section: int, label: str, max_steps: int = 20
                         ) -> int:
    answer = rest(daemon, "POST", "/api/trials", json={**QUICK, "section": section,
                                                       "label": label, "max_steps": max_steps})
    assert answer.status_code == 201, answer.text
    trial_id: int = answer.json()["id"]
    deadline = time.monotonic() + 90
    while rest(daemon, "GET", f"/api/trials/{trial_id}").json()["state"] != "completed":
        assert time.monotonic() < deadline, rest(daemon, "GET", f"/api/trials/{trial_id}").text
        await asyncio.sleep(0.2)
    return trial_id


async def move_and_wait(daemon: DaemonProcess, target: int) -> None:
    assert rest(daemon, "POST", "/api/rig/move", json={"actuator": "A", "target": target}
                ).status_code == 200
    deadline = time.monotonic() + 30
    while True:
        sample = status(daemon)["rig"]["latest_sample"]
        if sample and sample["ma_steps"] == target and not sample["moving"]:
            return
        assert time.monotonic() < deadline, sample
        await asyncio.sleep(0.1)


async def test_open_an_old_trial_edit_its_notes_and_tags_and_they_persist(
        browser: Browser, daemon: DaemonProcess, tmp_path: Path) -> None:
    old = await finished_trial(daemon, 2, "history: the old one", max_steps=200)
    other = await finished_trial(daemon, 4, "history: another")
    console = Console()
    page = await open_dashboard(browser, daemon, console, viewport={"width": 1600, "height": 1300})
    # Filter the browser down to section 2 of this test's label; open the old trial.
    await page.fill("#history-filter input[name=label]", "HISTORY:")
    await page.select_option("#history-filter select[name=section]", "2")
    await page.locator(f'#history-list tr[data-id="{other}"]').wait_for(state="detached",
                                                                          timeout=10000)
    row = page.locator(f'#history-list tr[data-id="{old}"]')
    await row.wait_for(timeout=10000)
    assert await page.locator("#history-list tbody tr").count() == 1
    await row.click()
    dialog = page.locator("#history-dialog")
    await dialog.wait_for(state="visible", timeout=10000)
    assert f"Trial {old}" in await page.inner_text("#hd-title")
    # The rows arrive after the dialog opens (it opens first: the plot needs its size).
    await expect(page.locator("#hd-rows tbody tr")).to_have_count(41, timeout=10000)
    events = await page.inner_text("#hd-events")
    assert "created" in events and "running" in events and "completed" in events
    hrefs = [await a.get_attribute("href") for a in await page.locator("#hd-downloads a").all()]
    assert hrefs == [f"/api/trials/{old}/csv?layout=paper", f"/api/trials/{old}/csv?layout=full"]
    # Edit and save; the answer is the daemon's, the list shows the tags.
    await page.fill("#hd-annotate textarea[name=notes]", "tendon B slack; re-tensioned after")
    await page.fill("#hd-annotate input[name=tags]", "keep, rig-2 , keep")
    await page.click("#hd-save")
    await page.wait_for_function(
        "document.querySelector('#hd-save-msg').textContent === 'saved'", timeout=10000)
    assert await page.input_value("#hd-annotate input[name=tags]") == "keep, rig-2"
    await page.wait_for_function(
        f"document.querySelector('#history-list tr[data-id=\"{old}\"]')"
        "?.textContent.includes('rig-2')", timeout=10000)
    # The screenshot: the whole list behind the opened trial.
    await page.fill("#history-filter input[name=label]", "")
    await page.select_option("#history-filter select[name=section]", "")
    await page.locator(f'#history-list tr[data-id="{other}"]').wait_for(timeout=10000)
    shots = DOCS_IMG if os.environ.get("CDMSENSE_UPDATE_DOCS") == "1" else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    await page.locator("#panel-history").scroll_into_view_if_needed()
    await page.screenshot(path=str(shots / "history.png"))
    assert (shots / "history.png").stat().st_size > 30_000
    # Kept in the store: the REST view and a fresh browser (no state carried over) show them.
    shown = rest(daemon, "GET", f"/api/trials/{old}").json()
    assert shown["notes"] == "tendon B slack; re-tensioned after"
    assert shown["tags"] == ["keep", "rig-2"]
    await page.context.close()
    again = await open_dashboard(browser, daemon, console)
    await again.fill("#history-filter input[name=tag]", "keep")
    await again.locator(f'#history-list tr[data-id="{other}"]').wait_for(state="detached",
                                                                           timeout=10000)
    row = again.locator(f'#history-list tr[data-id="{old}"]')
    await row.wait_for(timeout=10000)
    assert await again.locator("#history-list tbody tr").count() == 1
    await row.click()
    await again.locator("#history-dialog").wait_for(state="visible", timeout=10000)
    assert await again.input_value("#hd-annotate textarea[name=notes]") == shown["notes"]
    assert "annotated" in await again.inner_text("#hd-events")
    # An edit from elsewhere (another browser, a script) shows up without a reload...
    assert rest(daemon, "PATCH", f"/api/trials/{old}", json={"tags": ["keep", "elsewhere"]}
                ).status_code == 200
    await expect(again.locator("#hd-annotate input[name=tags]")).to_have_value(
        "keep, elsewhere", timeout=10000)
    await expect(row).to_contain_text("elsewhere", timeout=10000)
    # ... but never over what is being typed here.
    await again.fill("#hd-annotate textarea[name=notes]", "typing, not saved yet")
    assert rest(daemon, "PATCH", f"/api/trials/{old}", json={"tags": ["keep", "later"]}
                ).status_code == 200
    await expect(row).to_contain_text("later", timeout=10000)
    await again.wait_for_timeout(1500)  # past the dialog's refresh delay (600 ms)
    assert await again.input_value("#hd-annotate textarea[name=notes]") == "typing, not saved yet"
    await again.keyboard.press("Escape")  # closes the dialog, and nothing else
    await again.locator("#history-dialog").wait_for(state="hidden", timeout=5000)
    assert status(daemon)["estop"]["state"] != "estopped"
    await again.context.close()
    assert console.errors == []


async def test_an_older_list_answer_landing_late_does_not_replace_the_filtered_list(
        browser: Browser, daemon: DaemonProcess) -> None:
    """The list's refreshes overlap (the page's start, a reconnect, the filter typed into), and
    their answers can come in any order. The answer to the page's first, unfiltered request
    used to land after the filtered one and stay (seen in CI: two rows where the tag matched
    one). It is held back here to land last."""
    tagged = await finished_trial(daemon, 1, "late answer: tagged")
    await finished_trial(daemon, 1, "late answer: untagged")
    assert rest(daemon, "PATCH", f"/api/trials/{tagged}", json={"tags": ["late-answer"]}
                ).status_code == 200

    def unfiltered(url: str) -> bool:
        return "/api/trials?" in url and "tag=" not in url

    context = await answers_held_back(browser, re.compile(r"/api/trials\?"), 2.0, unfiltered)
    page = await context.new_page()
    async with page.expect_request(lambda r: unfiltered(r.url)):
        await page.goto(f"{daemon.base_url}/?token={daemon.token}")
    await page.fill("#history-filter input[name=tag]", "late-answer")
    await page.locator(f'#history-list tr[data-id="{tagged}"]').wait_for(timeout=10000)
    await page.wait_for_timeout(3000)  # past the held-back answers
    assert await page.locator("#history-list tbody tr").count() == 1
    assert await page.locator("#history-count").inner_text() == "1 trial"
    await context.unroute_all(behavior="wait")
    await context.close()


async def test_a_reload_shows_the_signals_from_before_it(browser: Browser,
                                                         daemon: DaemonProcess,
                                                         tmp_path: Path) -> None:
    # Something distinctive happens with no page open: actuator A out to 300 steps and back.
    await move_and_wait(daemon, 300)
    await move_and_wait(daemon, 0)
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    await page.wait_for_function("window.cdmsense.signals.loaded", timeout=10000)
    await page.select_option("#trace-window", "600")
    peak = await page.evaluate(
        "(() => { const c = window.cdmsense.chart; let m = -1;"
        " for (let j = 0; j < c.count; j++) m = Math.max(m, c.data.ma[j]); return m; })()")
    assert peak >= 290, "the move before the page opened is missing from its signals"
    # Zoomed into that past (from before the page opened), the view gets the daemon's full
    # resolution for exactly its window.
    await page.evaluate(
        "(() => { const c = window.cdmsense.chart; let at = 0, m = -1;"
        " for (let j = 0; j < c.count; j++)"
        "   if (c.data.ma[j] > m) { m = c.data.ma[j]; at = c.t[j]; }"
        " c.freeze(); c.windowS = 4; c.setEnd(Math.min(at + 1, c.newest - 0.5)); c.changed();"
        " })()")
    await page.wait_for_function("window.cdmsense.chart.detail !== null"
                                 " && window.cdmsense.chart.detail !== undefined", timeout=10000)
    detail = await page.evaluate(
        "(() => { const c = window.cdmsense.chart, d = c.detail;"
        " return { start: d.start, end: d.end, viewEnd: c.end, window: c.windowS,"
        "   peak: Math.max(...d.high.ma), n: d.t.length }; })()")
    assert detail["peak"] >= 290 and detail["n"] > 10
    assert detail["start"] <= detail["viewEnd"] - detail["window"] + 1e-3
    assert "full resolution" in await page.inner_text("#trace-view")
    # A reload is a new page: the past is there again, not only what came since.
    await page.reload()
    await page.wait_for_function("window.cdmsense && window.cdmsense.signals.loaded",
                                 timeout=15000)
    held = await page.evaluate("window.cdmsense.chart.newest - window.cdmsense.chart.oldest")
    assert held > 2.0
    # Freeze holds the view while data keep arriving; Live follows again.
    await page.click("#trace-freeze")
    assert "frozen" in await page.inner_text("#trace-view")
    count = await page.evaluate("window.cdmsense.chart.count")
    end = await page.evaluate("window.cdmsense.chart.end")
    await page.wait_for_function(f"window.cdmsense.chart.count > {count}", timeout=10000)
    assert await page.evaluate("window.cdmsense.chart.end") == end
    await page.click("#trace-freeze")
    assert "live" in await page.inner_text("#trace-view")
    # Zoom, pan back (leaves live), choose the signals.
    window_s = await page.evaluate("window.cdmsense.chart.windowS")
    await page.click("#trace-zoom-in")
    assert await page.evaluate("window.cdmsense.chart.windowS") == window_s / 2
    await page.click("#trace-back")
    assert not await page.evaluate("window.cdmsense.chart.live")
    await page.uncheck('[data-series="rl"]')
    assert await page.evaluate("window.cdmsense.chart.visible.rl") is False
    # The readout names each value with its unit and fits its panel.
    readout = page.locator("#trace-readout")
    text = await readout.inner_text()
    assert "ADC" in text and "mm" in text and "steps" in text
    assert await readout.evaluate("el => el.scrollWidth <= el.clientWidth + 1")
    await page.locator("#panel-traces").screenshot(path=str(tmp_path / "signals.png"))
    # Ticks at 1-2-5 steps with the decimals their step needs (no "-40.0" or "-1.77").
    ticks = await page.evaluate(
        "import('/static/js/plotter.js').then(({ niceTicks, tickLabel }) =>"
        " [[-40, 1480], [-1.77, 1.2], [529.1, 531.4]].map(([lo, hi]) => {"
        "   const { step, ticks } = niceTicks(lo, hi, 3);"
        "   return ticks.map((v) => tickLabel(v, step)); }))")
    assert ticks == [["0", "500", "1000"], ["-1", "0", "1"],
                     ["529.5", "530.0", "530.5", "531.0"]]
    assert console.errors == []
