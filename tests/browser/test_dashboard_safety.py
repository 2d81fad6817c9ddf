"""Safety and operator truth in the dashboard (issue 11), in headless Chromium on the twin.

The daemon here runs with a 1 µs model budget, so the model badge's over-budget state shows as
soon as the model answers, and without a camera, so the canvas must say there is none.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.async_api import Browser, Page, Request

from cdmsense.config import Settings
from support.browser import REPO, open_dashboard, posted, rest, rig_ready, status
from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SECTION_COUNTS = [round(d / Settings().mm_per_count) for d in Settings().section_depths_mm]
BETWEEN_1_AND_2 = (SECTION_COUNTS[0] + SECTION_COUNTS[1]) // 2


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    # The one-joint fast model (without a camera the daemon would pick the full-shape one):
    # these tests watch one joint's estimate age while the sensors slide to another section.
    # The twin's watchdog at 60 s: these tests are about the page's e-stop, and one trip of a
    # 2 s watchdog on a loaded machine (a CI run saw it) latched the e-stop for the rest of the
    # module; the watchdog's own tests are tests/firmware and tests/integration's.
    with running_daemon(tmp_path_factory.mktemp("safety"), "--rig", "sim", "--camera", "none",
                        "--model", str(REPO / "models" / "fast.onnx"),
                        env={"CDMSENSE_MODEL_BUDGET_US": "1",
                             "CDMSENSE_SIM_WATCHDOG_S": "60"}) as d:
        assert wait_until(lambda: rig_ready(d), 15), d.log_text()
        yield d


def estop_state(daemon: DaemonProcess) -> dict[str, Any]:
    return status(daemon)["estop"]  # type: ignore[no-any-return]


def reset(daemon: DaemonProcess) -> None:
    assert rest(daemon, "POST", "/api/rig/reset").status_code == 200


def slide_to(daemon: DaemonProcess, counts: int) -> None:
    answer = rest(daemon, "POST", "/api/rig/slide", json={"side": "B", "target": counts,
                                                           "wait": True})
    assert answer.status_code == 200, answer.text


def requests_to(page: Page, *paths: str) -> list[str]:
    seen: list[str] = []

    def on_request(request: Request) -> None:
        if any(request.url.endswith(p) for p in paths):
            seen.append(request.url)

    page.on("request", on_request)
    return seen


async def test_stop_works_with_no_token(browser: Browser, daemon: DaemonProcess) -> None:
    ctx = await browser.new_context(viewport={"width": 1600, "height": 1000},
                                  bypass_csp=True)  # for wait_for_function; see conftest
    page = await ctx.new_page()
    await page.goto(daemon.base_url + "/")  # no token: no cookie, read-only for the rest
    await page.wait_for_function("window.cdmsense && window.cdmsense.frames > 3")
    moving = rest(daemon, "POST", "/api/rig/move", json={"actuator": "A", "target": 1440})
    assert moving.status_code == 200, moving.text
    assert wait_until(lambda: status(daemon)["rig"]["latest_sample"]["moving"], 5)
    async with posted(page, "/api/rig/stop") as stopped:
        await page.click("#estop")
    assert (await stopped.value).status == 200
    assert wait_until(lambda: not status(daemon)["rig"]["latest_sample"]["moving"], 3)
    assert status(daemon)["rig"]["latest_sample"]["ma_steps"] < 1440
    estop = estop_state(daemon)
    assert estop["state"] == "estopped" and estop["source"] == "dashboard"
    assert estop["via"] == "dashboard-button" and estop["by"].startswith("127.0.0.1:")
    await page.wait_for_selector("#estop-banner:not(.hidden)")
    assert "E-STOPPED" in await page.locator("#estop-banner").inner_text()
    assert "dashboard" in await page.locator("#estop-text").inner_text()
    assert await page.locator('.act[data-actuator="A"] [data-jog="10"]').is_disabled()
    # The reset needs the token, and says so.
    await page.click("#estop-reset")
    await page.wait_for_function(
        "document.querySelector('#estop-reset-msg').textContent.includes('token')")
    assert estop_state(daemon)["state"] == "estopped"
    reset(daemon)
    await page.wait_for_selector("#estop-banner.hidden", state="attached", timeout=5000)
    assert estop_state(daemon)["state"] == "ready"
    back = rest(daemon, "POST", "/api/rig/move", json={"actuator": "A", "target": 0,
                                                       "wait": True, "timeout_s": 60})
    assert back.status_code == 200, back.text
    await ctx.close()


async def test_idle_model_and_the_no_camera_message_clear_of_the_axes(
        browser: Browser, daemon: DaemonProcess) -> None:
    slide_to(daemon, BETWEEN_1_AND_2)  # no section here: the model is not asked
    page = await open_dashboard(browser, daemon)
    await page.wait_for_function(
        "document.querySelector('#badge-model').textContent.includes('idle')", timeout=10000)
    badge = page.locator("#badge-model")
    assert "idle" in (await badge.get_attribute("class") or "")
    assert "ok" not in (await badge.get_attribute("class") or "").split()
    await page.wait_for_function(
        "window.cdmsense.shapeView.drawn.captions.length >= 2", timeout=10000)
    drawn = await page.evaluate("window.cdmsense.shapeView.drawn")
    assert any("not at a section" in c for c in drawn["captions"]), drawn["captions"]
    assert any("no camera" in c for c in drawn["captions"]), drawn["captions"]
    assert not any("no model" in c for c in drawn["captions"])  # a model is loaded
    boxes = drawn["boxes"]
    assert boxes["captions"] and boxes["axisLabels"]
    for caption in boxes["captions"]:
        assert caption["top"] >= boxes["plot"]["bottom"], (caption, boxes["plot"])
        for label in boxes["axisLabels"]:
            apart = (caption["right"] <= label["left"] or caption["left"] >= label["right"]
                     or caption["bottom"] <= label["top"] or caption["top"] >= label["bottom"])
            assert apart, (caption, label)


async def test_stale_estimates_are_greyed_with_their_age_and_off_the_curve(
        browser: Browser, daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    slide_to(daemon, SECTION_COUNTS[2])  # section 3: the model answers joint 3
    await page.wait_for_function(
        "window.cdmsense.shapeView.frame.joints.some((j) => j.n === 3 && !j.stale)",
        timeout=15000)
    # Answering at 20 Hz against a 1 µs budget: the badge is red and gives the figures, the
    # CPU time too (over 1 µs as well: a slow model, not a wait for a core).
    await page.wait_for_function(
        "document.querySelector('#badge-model').classList.contains('bad')", timeout=10000)
    text = await page.locator("#badge-model").inner_text()
    assert "p99" in text and "µs" in text and "budget" in text and "CPU p99" in text, text
    await page.wait_for_function(
        "document.querySelector('#joint-table tr[data-joint=\"3\"]').className === 'fresh'")
    slide_to(daemon, SECTION_COUNTS[4])  # section 5: joint 3's estimate ages
    await page.wait_for_function(
        "window.cdmsense.shapeView.frame.joints.some((j) => j.n === 3 && j.stale)",
        timeout=15000)
    await page.wait_for_timeout(400)  # the table is redrawn five times a second
    row = page.locator('#joint-table tr[data-joint="3"]')
    assert await row.get_attribute("class") == "stale"
    age = await row.locator("td.age").inner_text()
    assert age.startswith("stale · ") and age.endswith(" s"), age
    assert await row.locator("td.err").inner_text() == "–"
    frame = await page.evaluate("window.cdmsense.shapeView.frame")
    # Off the curve: it runs through the current estimates only (8 points a segment + the end).
    fresh = [j for j in frame["joints"] if not j["stale"]]
    assert [j["n"] for j in fresh] == [5], frame["joints"]
    assert len(frame["curve"]) == 8 * len(fresh) + 1
    drawn = await page.evaluate("window.cdmsense.shapeView.drawn")
    styles = {j["n"]: j["style"] for j in drawn["joints"]}
    assert styles[3] == "stale" and styles[5] == "estimate", styles
    assert any("older than 2.0 s" in c for c in drawn["captions"]), drawn["captions"]


async def test_start_trial_says_it_queues_and_the_queue_can_be_emptied(
        browser: Browser, daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    form = "#trial-form"

    async def fill(max_steps: int, label: str) -> None:
        await page.select_option(f"{form} select[name=direction]", "positive")
        await page.fill(f"{form} input[name=max_steps]", str(max_steps))
        await page.fill(f"{form} input[name=settle_s]", "0.2")
        await page.fill(f"{form} input[name=samples_per_step]", "2")
        await page.fill(f"{form} input[name=frames_per_step]", "0")
        await page.fill(f"{form} input[name=label]", label)

    await fill(1440, "long one")
    async with posted(page, "/api/trials") as first:
        await page.click("#trial-start")
    running = (await (await first.value).json())["id"]
    await page.wait_for_function(
        "document.querySelector('#trial-start').textContent === 'Queue trial'", timeout=20000)
    await fill(20, "waits")
    async with posted(page, "/api/trials") as second:
        await page.click("#trial-start")
    queued = (await (await second.value).json())["id"]
    message = await page.locator("#trial-msg").inner_text()
    assert f"Trial {queued} queued" in message and f"behind trial {running}" in message, message
    item = page.locator(f'#queue-list li[data-trial="{queued}"]')
    await item.wait_for(timeout=5000)
    assert "waits" in await item.inner_text() and "0–20 by 10 steps" in await item.inner_text()
    # The running trial stays in view.
    assert f"Trial {running}" in await page.locator("#trial-title").inner_text()
    await item.locator("button[data-act=remove]").click()
    await page.wait_for_selector(f'#queue-list li[data-trial="{queued}"]', state="detached")
    assert rest(daemon, "GET", f"/api/trials/{queued}").json()["reason"] == (
        "removed from the queue by request")
    assert rest(daemon, "POST", f"/api/trials/{running}/abort").status_code == 200
    assert wait_until(lambda: rest(daemon, "GET", f"/api/trials/{running}").json()["state"]
                      == "aborted", 30)


async def test_zero_asks_first_and_esc_closes_the_question_without_a_stop(
        browser: Browser, daemon: DaemonProcess) -> None:
    # The encoders read the bend too (E = depth ± 7.5 mm·Θ): zero them with the CDM straight and
    # still, or they move off 0 as an aborted trial before this one finishes going home. Idle
    # is also when Esc only closes a dialog: while anything moves it stops.
    assert wait_until(lambda: (lambda st: st["trial"] is None and st["rig"]["latest_sample"][
        "ma_steps"] == st["rig"]["latest_sample"]["mb_steps"] == 0
        and not st["rig"]["latest_sample"]["flags"] & 1)(status(daemon)), 30)
    page = await open_dashboard(browser, daemon)
    sent = requests_to(page, "/api/rig/zero", "/api/rig/stop")
    await page.click("#btn-zero")
    dialog = page.locator("#zero-dialog")
    await dialog.wait_for()
    assert "current positions become 0" in await dialog.inner_text()
    await page.keyboard.press("Escape")
    await page.wait_for_selector("#zero-dialog", state="hidden")
    await page.wait_for_timeout(300)
    assert sent == [] and estop_state(daemon)["state"] == "ready"
    encoders = status(daemon)["rig"]["latest_sample"]["el_counts"]
    assert encoders != 0  # the racks sit at a section from the tests before
    await page.click("#btn-zero")
    async with posted(page, "/api/rig/zero") as zeroed:
        await page.click("#zero-confirm")
    assert (await zeroed.value).status == 200
    assert wait_until(lambda: abs(status(daemon)["rig"]["latest_sample"]["el_counts"]) < 20, 5)
    assert estop_state(daemon)["state"] == "ready"


# --- the operator prompt needs a rig without motorised racks: the twin alone, --no-slide ----


@pytest.fixture
def handslid(tmp_path: Path) -> Iterator[DaemonProcess]:
    link = tmp_path / "rig.tty"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    twin = subprocess.Popen([sys.executable, "-m", "cdmsense.cli", "sim-rig", "--link",
                             str(link), "--no-slide"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    try:
        assert wait_until(link.exists, 15), "sim-rig did not create its link"
        with running_daemon(tmp_path / "data", "--rig", str(link)) as d:
            assert wait_until(lambda: rig_ready(d), 15), d.log_text()
            yield d
    finally:
        twin.send_signal(signal.SIGINT)
        twin.wait(10)


async def test_hide_closes_the_operator_prompt_but_esc_with_a_dialog_open_stops_the_trial(
        browser: Browser, handslid: DaemonProcess) -> None:
    page = await open_dashboard(browser, handslid)
    stops = requests_to(page, "/api/rig/stop")
    created = rest(handslid, "POST", "/api/trials", json={
        "section": 2, "direction": "positive", "max_steps": 20, "frames_per_step": 0})
    assert created.status_code == 201, created.text
    trial_id = created.json()["id"]
    prompt = page.locator("#prompt-dialog")
    await page.wait_for_selector("#prompt-dialog[open]", timeout=15000)
    assert "section 2" in (await page.locator("#prompt-title").inner_text()).lower()
    await prompt.locator("button", has_text="Hide").click()
    await page.wait_for_selector("#prompt-dialog", state="hidden")
    await page.wait_for_timeout(500)
    assert stops == []
    assert estop_state(handslid)["state"] == "ready"
    trial = rest(handslid, "GET", f"/api/trials/{trial_id}").json()
    assert trial["state"] == "running" and "operator" in (trial["activity"] or ""), trial
    # With a trial under way, Esc is the e-stop at the first press, even with a dialog open
    # (here a model's figure, enlarged): it closes the dialog too. It used to close the dialog
    # and nothing else, so the operator's first Esc did not stop the trial.
    await page.click('#model-figures [data-figure="fig6"]')
    await page.wait_for_selector("#figure-dialog[open]", timeout=5000)
    async with posted(page, "/api/rig/stop") as stopped:
        await page.keyboard.press("Escape")
    assert (await stopped.value).status == 200
    await page.wait_for_selector("#figure-dialog", state="hidden", timeout=5000)
    assert estop_state(handslid)["via"] == "dashboard-key"
    deadline = time.monotonic() + 10
    while rest(handslid, "GET", f"/api/trials/{trial_id}").json()["state"] != "aborted":
        assert time.monotonic() < deadline
        await asyncio.sleep(0.1)
    reset(handslid)
    assert estop_state(handslid)["state"] == "ready"
