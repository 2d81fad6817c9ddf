"""The dashboard attacked in headless Chromium against the real daemon on the twin: hostile
window sizes and pixel ratios, resizes while frames stream, a stream that dies silently (a
laptop that slept: the socket stays open, nothing arrives), a history dialog left open.

Each test here failed on the dashboard of e033be8 (see the report of branch s26-dash)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from playwright.async_api import Browser, Page, WebSocketRoute

from support.browser import Console, open_dashboard, rest
from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# Every canvas: its bitmap (px), its box (CSS px) and the page's pixel ratio.
CANVASES = """() => Object.fromEntries(
  ['shape-canvas', 'trace-canvas', 'model-plot', 'hd-plot'].map((id) => {
  const c = document.getElementById(id);
  return [id, { w: c.width, h: c.height, cw: c.clientWidth, ch: c.clientHeight }];
}))"""

SHAPE_CAPTIONS = """(() => { const v = window.cdmsense.shapeView;
  return { w: v.canvas.width, room: v.drawn.room, boxes: v.drawn.boxes.captions }; })()"""


async def until(predicate: Callable[[], bool], timeout_s: float) -> bool:
    """Poll without blocking the loop (Playwright's route handlers run on it)."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not predicate():
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.05)
    return True

async def bitmaps_follow_their_boxes(page: Page, timeout_s: float = 5.0) -> dict[str, Any]:
    """Wait until every laid-out canvas's bitmap is its box times the pixel ratio (each one
    drew itself again at its new size); returns the last sizes seen."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    while True:
        dpr = await page.evaluate("devicePixelRatio")
        sizes: dict[str, Any] = await page.evaluate(CANVASES)
        off = {k: v for k, v in sizes.items() if v["cw"] > 0 and (
            abs(v["w"] - round(v["cw"] * dpr)) > 1 or abs(v["h"] - round(v["ch"] * dpr)) > 1)}
        if not off:
            return sizes
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"canvases not redrawn at their size (dpr {dpr}): {off}")
        await asyncio.sleep(0.1)


async def test_hostile_sizes_and_resizes_while_streaming(
        browser: Browser, daemon: DaemonProcess) -> None:
    # A phone at pixel ratio 3, then squeezed, huge (2560 x 1440), a sliver and back.
    width, height, dpr = 320, 480, 3
    console = Console()
    page = await open_dashboard(browser, daemon, console,
                                viewport={"width": width, "height": height},
                                device_scale_factor=dpr)
    await page.wait_for_function(
        "document.getElementById('model-plot').width > 0", timeout=15000)
    await bitmaps_follow_their_boxes(page)
    # Nothing wider than a phone's page (the models panel's two columns made it 539 px wide
    # at 320, to be scrolled sideways).
    assert await page.evaluate("document.documentElement.scrollWidth") <= width
    # Squeezed, huge, a sliver, then back, frames streaming all the while.
    for w, h in ((200, 150), (2560, 1440), (320, 100), (800, 300), (width, height)):
        await page.set_viewport_size({"width": w, "height": h})
        await bitmaps_follow_their_boxes(page)
        # The shape's messages fit the canvas, whole (they were cut off at both ends).
        shape = await page.evaluate(SHAPE_CAPTIONS)
        if shape["room"]:
            assert shape["boxes"], shape
            assert all(b["left"] >= 0 and b["right"] <= shape["w"] for b in shape["boxes"]), (
                w, h, shape)
    # The panels hidden (a collapsed layout) and shown again.
    panels = "['panel-shape', 'panel-traces', 'panel-models']"
    await page.evaluate(f"for (const id of {panels}) document.getElementById(id).hidden = true")
    await page.wait_for_timeout(300)
    await page.evaluate(f"for (const id of {panels}) document.getElementById(id).hidden = false")
    sizes = await bitmaps_follow_their_boxes(page)
    assert all(v["w"] > 0 for v in sizes.values()), sizes
    assert await page.evaluate("window.cdmsense.shapeView.drawn.room") is True
    frames = await page.evaluate("window.cdmsense.frames")
    await page.wait_for_function(f"window.cdmsense.frames > {frames + 3}", timeout=5000)
    assert console.errors == []
    await page.context.close()


async def test_a_silently_dead_stream_is_noticed_and_the_page_reconnects(
        browser: Browser, daemon: DaemonProcess) -> None:
    # A laptop that slept, a NAT entry dropped: the socket stays open and nothing arrives, no
    # close ever comes. The page used to show "stream 20 Hz" over a frozen shape for ever.
    mode = {"now": "pass"}
    opened: list[str] = []

    async def route(ws: WebSocketRoute) -> None:
        opened.append(mode["now"])
        if mode["now"] == "refuse":
            await ws.close(code=1011, reason="refused by the test")
            return
        server = ws.connect_to_server()
        # "silent": the daemon's frames are swallowed; the page's socket stays open.
        server.on_message(lambda message: ws.send(message) if mode["now"] == "pass" else None)

    console = Console()
    ctx = await browser.new_context(viewport={"width": 1600, "height": 1000}, bypass_csp=True)
    await ctx.route_web_socket("**/ws/shape", route)
    page = await ctx.new_page()
    console.attach(page)
    await page.goto(f"{daemon.base_url}/?token={daemon.token}")
    await page.wait_for_function("window.cdmsense && window.cdmsense.frames > 3", timeout=15000)
    await page.wait_for_function(
        "document.querySelector('#badge-stream').textContent.includes('Hz')", timeout=5000)

    mode["now"] = "silent"
    # Noticed within a few seconds (the daemon's status shows newer frames), and the badge no
    # longer claims a live rate.
    await page.wait_for_function(
        "!document.querySelector('#badge-stream').classList.contains('ok')", timeout=10000)
    assert await until(lambda: len(opened) >= 2, 15), opened

    # Refused from now on: the retries back off, and the badge counts down to the next one.
    mode["now"] = "refuse"
    assert await until(lambda: opened.count("refuse") >= 2, 20), opened
    await page.wait_for_function(
        "/retry in [1-9]/.test(document.querySelector('#badge-stream').textContent)",
        timeout=15000)
    first = await page.locator("#badge-stream").inner_text()
    await page.wait_for_timeout(500)
    second = await page.locator("#badge-stream").inner_text()
    if "retry in" in second:  # else the retry came meanwhile
        assert float(second.split("retry in ")[1].split()[0]) < float(
            first.split("retry in ")[1].split()[0]), (first, second)
    assert await page.evaluate("window.cdmsense.shapeView.live") is False

    # Back: frames flow again and the badge says so.
    mode["now"] = "pass"
    frames = await page.evaluate("window.cdmsense.frames")
    await page.wait_for_function(f"window.cdmsense.frames > {frames + 10}", timeout=20000)
    await page.wait_for_function(
        "document.querySelector('#badge-stream').textContent.includes('Hz')", timeout=5000)
    assert [e for e in console.errors if "pageerror" in e] == []
    await ctx.close()


async def test_a_history_dialog_left_open_does_not_pile_up_listeners(
        browser: Browser, daemon: DaemonProcess) -> None:
    # A trial with no rows (aborted at once): its dialog draws "no rows yet", and every refresh
    # of the open dialog (each state change, each edit elsewhere) used to add two listeners.
    answer = rest(daemon, "POST", "/api/trials", json={
        "section": 2, "direction": "positive", "max_steps": 1440, "increment": 10,
        "settle_s": 0, "samples_per_step": 1, "frames_per_step": 0, "label": "no rows"})
    assert answer.status_code == 201, answer.text
    trial = answer.json()["id"]
    assert rest(daemon, "POST", f"/api/trials/{trial}/abort").status_code == 200
    assert wait_until(lambda: rest(daemon, "GET", f"/api/trials/{trial}").json()["state"]
                      == "aborted", 30)
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    for _ in range(20):
        await page.evaluate(f"window.cdmsense.history.show('trials', {trial})")
    await page.wait_for_selector("#history-dialog[open]")
    cdp = await page.context.new_cdp_session(page)
    listeners = 0
    for selector in ("#hd-annotate textarea[name=notes]", "#hd-annotate input[name=tags]"):
        handle = await cdp.send("Runtime.evaluate",
                                {"expression": f"document.querySelector('{selector}')"})
        found = await cdp.send("DOMDebugger.getEventListeners",
                               {"objectId": handle["result"]["objectId"]})
        listeners += len(found["listeners"])
    assert listeners <= 2, listeners
    # Typing still marks it as being edited (a refresh must not overwrite it).
    await page.fill("#hd-annotate textarea[name=notes]", "typed")
    assert await page.get_attribute("#hd-annotate", "data-dirty") == "1"
    assert await page.locator("#hd-rows-count").inner_text() == "0 rows"
    # The dialog's plot is drawn again at its new width when the window changes.
    await page.set_viewport_size({"width": 900, "height": 900})
    await bitmaps_follow_their_boxes(page)
    assert console.errors == []
    await page.context.close()


async def test_a_rig_down_at_page_load_is_said_on_the_canvas(
        browser: Browser, tmp_path: Path) -> None:
    # No rig at all (its port missing): the stream is up and silent. The canvas said "waiting
    # for the shape stream", which is up; it says the rig is not connected.
    with running_daemon(tmp_path, "--rig", str(tmp_path / "no-such-port")) as d:
        console = Console()
        ctx = await browser.new_context(viewport={"width": 1600, "height": 1000},
                                        bypass_csp=True)
        page = await ctx.new_page()
        console.attach(page)
        await page.goto(f"{d.base_url}/?token={d.token}")
        await page.wait_for_function(
            "window.cdmsense && window.cdmsense.shapeView.drawn.captions.some("
            "(c) => c.includes('the rig is not connected'))", timeout=15000)
        assert await page.locator("#badge-rig").inner_text() == "rig disconnected"
        assert "stream" in await page.locator("#badge-stream").inner_text()
        assert console.errors == []
        await ctx.close()
