"""The dashboard in headless Chromium against the real daemon on the twin."""

from __future__ import annotations

import asyncio
import time

import pytest
from playwright.async_api import Browser, Page

from cdmsense.config import Settings
from support.browser import Console, open_dashboard, posted, rest, status
from support.daemon import DaemonProcess, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]


async def canvas_png(page: Page, selector: str) -> bytes:
    return await page.locator(selector).screenshot()


async def wait_steps(daemon: DaemonProcess, actuator: str, target: int, timeout_s: float = 20
                     ) -> None:
    key = "ma_steps" if actuator == "A" else "mb_steps"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = status(daemon)["rig"]["latest_sample"]
        if sample and sample[key] == target and not sample["moving"]:
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"actuator {actuator} did not reach {target}: {sample}")


async def test_loads_without_console_errors_and_sets_the_cookie(browser: Browser,
                                                                daemon: DaemonProcess) -> None:
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    assert "token=" not in page.url  # the token became the HttpOnly cookie
    cookies = {c["name"]: c for c in await page.context.cookies()}
    cookie = cookies["cdmsense_token"]
    assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
    await page.wait_for_selector("#badge-rig.ok", timeout=10000)
    await page.wait_for_function(
        "document.querySelector('#badge-stream').textContent.includes('Hz')")
    assert await page.locator("#estop").is_visible()
    assert "Esc" in (await page.locator("#estop").inner_text())
    await page.wait_for_timeout(1500)  # panels finish their first requests
    assert console.errors == []


async def test_jog_moves_the_rig_and_the_canvases_change(browser: Browser,
                                                         daemon: DaemonProcess) -> None:
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    await page.wait_for_timeout(500)
    shape_before = await canvas_png(page, "#shape-canvas")
    traces_before = await canvas_png(page, "#trace-canvas")
    jog = page.locator('.act[data-actuator="A"] [data-jog="100"]')
    await jog.click()
    await wait_steps(daemon, "A", 100)
    await page.wait_for_function("window.cdmsense.state.lastSample.ma === 100")
    await page.fill("#target-A", "600")
    await page.click('form.move[data-actuator="A"] button')
    await wait_steps(daemon, "A", 600)
    await page.wait_for_timeout(600)
    assert await canvas_png(page, "#trace-canvas") != traces_before
    frame = await page.evaluate("window.cdmsense.shapeView.frame")
    if frame["joints"]:
        assert await canvas_png(page, "#shape-canvas") != shape_before
    assert frame["sample"]["ma"] == 600
    # Out of bounds: refused in the page, nothing sent.
    await page.fill("#target-A", "2000")
    await page.click('form.move[data-actuator="A"] button')
    await page.wait_for_selector("#rig-msg.bad")
    assert "0 … 1440" in await page.locator("#rig-msg").inner_text()
    assert status(daemon)["rig"]["latest_sample"]["ma_steps"] == 600
    await page.fill("#target-A", "0")
    await page.click('form.move[data-actuator="A"] button')
    await wait_steps(daemon, "A", 0)
    assert console.errors == []


async def test_shape_canvas_follows_the_joints(browser: Browser, daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    # The model answers only with the sensors at a section: slide both racks to section 3.
    section_3_counts = round(Settings().section_depths_mm[2] / Settings().mm_per_count)
    slid = rest(daemon, "POST", "/api/rig/slide",
                json={"side": "B", "target": section_3_counts, "wait": True})
    assert slid.status_code == 200, slid.text
    await page.wait_for_function(
        "window.cdmsense.shapeView.frame && window.cdmsense.shapeView.frame.joints.length > 0",
        timeout=20000)
    before = await canvas_png(page, "#shape-canvas")
    rest(daemon, "POST", "/api/rig/move", json={"actuator": "A", "target": 1200, "wait": True,
                                                "timeout_s": 60})
    await page.wait_for_timeout(800)
    assert await canvas_png(page, "#shape-canvas") != before
    rest(daemon, "POST", "/api/rig/move", json={"actuator": "A", "target": 0, "wait": True,
                                                "timeout_s": 60})


async def test_escape_and_the_button_are_the_estop(browser: Browser,
                                                   daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    for trigger in ("key", "button"):
        moving = rest(daemon, "POST", "/api/rig/move", json={"actuator": "B", "target": 1440})
        assert moving.status_code in (200, 202), moving.text
        assert wait_until(lambda: status(daemon)["rig"]["latest_sample"]["moving"], 5)
        async with posted(page, "/api/rig/stop") as stopped:
            if trigger == "key":
                await page.locator("#trial-form input[name=label]").focus()  # even while typing
                await page.keyboard.press("Escape")
            else:
                await page.click("#estop")
        assert (await stopped.value).status == 200
        assert wait_until(lambda: not status(daemon)["rig"]["latest_sample"]["moving"], 3)
        mb = status(daemon)["rig"]["latest_sample"]["mb_steps"]
        assert mb < 1440
        await page.wait_for_selector("#toast:not(.hidden)")
        assert "E-STOP" in await page.locator("#toast").inner_text()
        # Latched: the next move is refused until the reset, which moves nothing.
        refused = rest(daemon, "POST", "/api/rig/move", json={"actuator": "B", "target": 0})
        assert refused.status_code == 409 and "e-stop" in refused.json()["detail"]
        assert status(daemon)["estop"]["via"] == (
            "dashboard-key" if trigger == "key" else "dashboard-button")
        assert rest(daemon, "POST", "/api/rig/reset").status_code == 200
        assert status(daemon)["rig"]["latest_sample"]["mb_steps"] == mb
    back = rest(daemon, "POST", "/api/rig/move", json={"actuator": "B", "target": 0, "wait": True,
                                                       "timeout_s": 60})
    assert back.status_code == 200, back.text


async def test_two_browsers_both_see_the_stream(browser: Browser, daemon: DaemonProcess) -> None:
    first = await open_dashboard(browser, daemon)
    second = await open_dashboard(browser, daemon)
    counts = [await p.evaluate("window.cdmsense.frames") for p in (first, second)]
    await first.wait_for_timeout(1500)
    later = [await p.evaluate("window.cdmsense.frames") for p in (first, second)]
    assert all(b - a >= 20 for a, b in zip(counts, later, strict=True)), (counts, later)  # 20 Hz
    seqs = [await p.evaluate("window.cdmsense.shapeView.frame.seq") for p in (first, second)]
    assert abs(seqs[0] - seqs[1]) <= 5
    clients = (await first.request.get(daemon.base_url + "/api/shape")).ok
    assert clients


async def test_server_422_detail_shows_under_the_field(browser: Browser,
                                                       daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    assert not await page.locator("#panel-trials.unavailable").count(), "trials panel missing"
    await page.fill("#trial-form input[name=max_steps]", "25")
    await page.fill("#trial-form input[name=increment]", "10")
    async with posted(page, "/api/trials") as answer:
        await page.click("#trial-start")
    assert (await answer.value).status == 422
    message = page.locator('#trial-form [data-err="max_steps"]')
    await message.wait_for()
    assert "multiple of increment" in await message.inner_text()
    assert await page.locator("#trial-form input[name=max_steps].invalid").count() == 1


async def test_read_only_without_the_token(browser: Browser, daemon: DaemonProcess) -> None:
    ctx = await browser.new_context(bypass_csp=True)  # for wait_for_function; see conftest
    page = await ctx.new_page()
    await page.goto(daemon.base_url + "/")
    await page.wait_for_function("window.cdmsense && window.cdmsense.frames > 3")
    await page.click('.act[data-actuator="A"] [data-jog="10"]')
    await page.wait_for_selector("#banner.info")
    assert "token" in await page.locator("#banner").inner_text()
    await ctx.close()
