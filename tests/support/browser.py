"""Helpers of the browser tests (tests/browser): Chromium, the dashboard page, REST calls."""

from __future__ import annotations

import asyncio
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
from playwright.async_api import Browser, BrowserContext, ConsoleMessage, Page, Response, Route

from support.daemon import DaemonProcess
from support.ports import free_port as free_port  # a port of this worker's slice

CHROMIUM = os.environ.get("CDMSENSE_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
REPO = Path(__file__).resolve().parents[2]
DOCS_IMG = REPO / "docs" / "img"


def chromium_present() -> bool:
    return os.path.exists(CHROMIUM) or shutil.which("chromium") is not None


def rig_ready(daemon: DaemonProcess) -> bool:
    try:
        return bool(httpx.get(daemon.base_url + "/api/status").json()["rig"]["connected"])
    except httpx.HTTPError:
        return False


@dataclass
class ExternalDaemon:
    """A daemon someone else started (``CDMSENSE_BROWSER_DAEMON="URL TOKEN"``)."""

    base_url: str
    token: str

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


# A part the daemon was built without answers 503 ("... not running in this daemon"); the
# browser logs that as a failed resource load. The page shows it as "not available" instead.
OPTIONAL_PARTS = ("/api/trials", "/api/campaigns", "/api/models", "/api/calibration")


@dataclass
class Console:
    """Console errors and uncaught exceptions seen by a page."""

    errors: list[str] = field(default_factory=list)

    def attach(self, page: Page) -> None:
        def on_console(msg: ConsoleMessage) -> None:
            if msg.type != "error":
                return
            url = msg.location.get("url", "")
            if "status of 503" in msg.text and url.split("?")[0].endswith(OPTIONAL_PARTS):
                return
            self.errors.append(f"console: {msg.text} ({url})")

        page.on("console", on_console)
        page.on("pageerror", lambda exc: self.errors.append(f"pageerror: {exc}"))


async def open_dashboard(browser: Browser, daemon: DaemonProcess, console: Console | None = None,
                         **context: Any) -> Page:
    """A fresh context at the printed URL (``/?token=…``), as an operator opens it."""
    context.setdefault("viewport", {"width": 1600, "height": 1000})
    # Playwright's wait_for_function evaluates its predicate as a string in the page, which
    # the dashboard's CSP (no eval) forbids; test_csrf::test_the_dashboard_runs_under_its_csp
    # loads the page without this and checks that the policy breaks nothing.
    context.setdefault("bypass_csp", True)
    ctx = await browser.new_context(**context)
    page = await ctx.new_page()
    if console is not None:
        console.attach(page)
    await page.goto(f"{daemon.base_url}/?token={daemon.token}")
    await page.wait_for_function("window.cdmsense && window.cdmsense.frames > 3", timeout=15000)
    return page


def posted(page: Page, path: str, **kw: Any) -> Any:
    """Wait for the page's POST to ``path`` (a path, no query). A glob such as ``**/api/trials``
    also matches the page's own GETs of that path (the history panel reloads on every trial
    event and every reconnect), which is how a test once read a 200 list as its POST's answer."""
    def is_it(response: Response) -> bool:
        return (response.request.method == "POST"
                and urlsplit(response.url).path == path)
    return page.expect_response(is_it, **kw)


async def answers_held_back(browser: Browser, url: re.Pattern[str], delay_s: float,
                            holds: Callable[[str], bool] = lambda _url: True) -> BrowserContext:
    """A context (as :func:`open_dashboard` makes one) whose answers to requests matching
    ``url`` (and ``holds``) reach the page ``delay_s`` late: the daemon answers at once, the
    page sees it later. It opens the window of a race between an answer and the events."""
    async def late(route: Route) -> None:
        if not holds(route.request.url):
            await route.continue_()
            return
        answer = await route.fetch()
        await asyncio.sleep(delay_s)
        await route.fulfill(response=answer)

    context = await browser.new_context(bypass_csp=True, viewport={"width": 1600, "height": 1000})
    await context.route(url, late)
    return context


async def drawn_frame(page: Page, condition: str, timeout_ms: float = 30000
                      ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The shape view's frame and what was drawn of it, read together once ``condition`` (a JS
    expression over ``f``, the frame, and ``d``, the drawn record) holds. Frames arrive between
    two ``evaluate`` calls, and ``drawn`` lags ``frame`` until the next animation frame draws
    it, so the two are taken from one read with nothing waiting to be drawn (a CI run once
    compared a band drawn from one frame with the next frame's radii)."""
    handle = await page.wait_for_function(
        "(() => { const v = window.cdmsense.shapeView; const f = v.frame; const d = v.drawn;"
        f" return !v.dirty && f && d && ({condition}) ? {{ frame: f, drawn: d }} : null; }})()",
        timeout=timeout_ms)
    both = await handle.json_value()
    return both["frame"], both["drawn"]


def rest(daemon: DaemonProcess, method: str, path: str, **kw: Any) -> httpx.Response:
    return httpx.request(method, daemon.base_url + path, headers=daemon.auth, timeout=10, **kw)


def status(daemon: DaemonProcess) -> dict[str, Any]:
    return httpx.get(daemon.base_url + "/api/status", timeout=10).json()  # type: ignore[no-any-return]


async def r90_cells(page: Page, joints: tuple[int, ...] = (1, 2, 3, 4, 5),
                    timeout_ms: float = 5000) -> list[str]:
    """The joint table's r90 column, once each of ``joints`` shows an interval: the page
    refreshes the table from the latest frame every 200 ms, so a frame just drawn may not be in
    it yet."""
    ready = " && ".join(
        f"(document.querySelector('#joint-table tr[data-joint=\"{n}\"] td.r90')?.textContent"
        " ?? '').startsWith('± ')" for n in joints)
    await page.wait_for_function(f"(() => {ready})()", timeout=timeout_ms)
    return await page.locator("#joint-table td.r90").all_inner_texts()
