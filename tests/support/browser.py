"""Helpers of the browser tests (tests/browser): Chromium, the dashboard page, REST calls."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from playwright.async_api import Browser, ConsoleMessage, Page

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


def rest(daemon: DaemonProcess, method: str, path: str, **kw: Any) -> httpx.Response:
    return httpx.request(method, daemon.base_url + path, headers=daemon.auth, timeout=10, **kw)


def status(daemon: DaemonProcess) -> dict[str, Any]:
    return httpx.get(daemon.base_url + "/api/status", timeout=10).json()  # type: ignore[no-any-return]
