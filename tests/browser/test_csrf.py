"""Cross-site request forgery from another port of 127.0.0.1, in real Chromium.

The operator has the dashboard open (its HttpOnly, SameSite=Strict cookie is in the browser)
and visits a page served by another program on the same host. ``SameSite`` does not separate
ports, so the browser sends the cookie along with that page's requests: a plain
``<form method=POST enctype=text/plain>`` and a ``fetch(..., {mode: "no-cors", credentials:
"include"})``. The daemon must refuse both by their origin: nothing queued, nothing aborted.
From the dashboard's own origin the e-stop still works.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest
from playwright.async_api import Browser

from support.browser import Console, open_dashboard, rest
from support.daemon import DaemonProcess

pytestmark = [pytest.mark.browser, pytest.mark.slow]

LONG_TRIAL = {"section": 1, "direction": "positive", "max_steps": 1440, "increment": 10,
              "settle_s": 0.05, "samples_per_step": 2, "frames_per_step": 0}


def attacker_pages(daemon_url: str, trial_id: int) -> dict[str, str]:
    form = f"""<!doctype html><title>free stuff</title>
<form id="f" method="POST" enctype="text/plain" action="{daemon_url}/api/campaigns">
  <input type="hidden" name='{{"label": "forged", "x":"' value='"}}'>
</form>
<script>document.getElementById("f").submit();</script>"""
    fetches = f"""<!doctype html><title>free stuff</title>
<script>
const base = "{daemon_url}";
const shots = ["/api/trials/{trial_id}/abort", "/api/trials/{trial_id}/pause", "/api/campaigns",
               "/api/rig/zero"];
window.done = Promise.all(shots.map((p) => fetch(base + p, {{
  method: "POST", mode: "no-cors", credentials: "include",
  headers: {{"Content-Type": "text/plain"}}, body: "{{}}"}}).then(() => "answered", String)));
</script>"""
    return {"/form.html": form, "/fetch.html": fetches}


@pytest.fixture
def attacker(daemon: DaemonProcess) -> Iterator[tuple[str, dict[str, str]]]:
    pages: dict[str, str] = {}

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = pages.get(self.path.split("?")[0], "not here").encode()
            self.send_response(200 if self.path in pages else 404)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", pages
    finally:
        server.shutdown()
        server.server_close()


async def test_a_page_on_another_port_can_neither_queue_nor_abort(
        browser: Browser, daemon: DaemonProcess, attacker: tuple[str, dict[str, str]]) -> None:
    evil, pages = attacker
    assert evil.rsplit(":", 1)[1] != daemon.base_url.rsplit(":", 1)[1]
    campaigns_before = rest(daemon, "GET", "/api/campaigns").json()
    created = rest(daemon, "POST", "/api/trials", json=LONG_TRIAL)
    assert created.status_code == 201, created.text
    tid = created.json()["id"]
    try:
        for _ in range(200):
            if rest(daemon, "GET", f"/api/trials/{tid}").json()["state"] == "running":
                break
            await asyncio.sleep(0.05)
        pages.update(attacker_pages(daemon.base_url, tid))

        dashboard = await open_dashboard(browser, daemon)  # the operator's browser, with cookie
        context = dashboard.context
        assert any(c["name"] == "cdmsense_token" for c in await context.cookies())

        page = await context.new_page()
        async with page.expect_response(lambda r: "/api/campaigns" in r.url) as posted:
            await page.goto(f"{evil}/form.html")
        refused = await posted.value
        assert refused.status == 403, await refused.text()
        assert "cross-origin" in await refused.text()

        seen: dict[str, object] = {}
        page.on("response", lambda r: seen.__setitem__(r.url.split(daemon.base_url)[-1],
                                                        r.status))
        page.on("requestfailed", lambda r: seen.__setitem__(r.url.split(daemon.base_url)[-1],
                                                             r.failure))
        await page.goto(f"{evil}/fetch.html")
        # Opaque to the page either way (and its own answer blocked by CORP: "Failed to
        # fetch"); what matters is what the daemon answered, which the browser saw.
        await page.evaluate("window.done")
        shots = [f"/api/trials/{tid}/abort", f"/api/trials/{tid}/pause", "/api/campaigns",
                 "/api/rig/zero"]
        for _ in range(100):
            if all(shot in seen for shot in shots):
                break
            await asyncio.sleep(0.05)
        # Each reached the daemon: its answer came back (the 403), or came back and was kept
        # from the page by Cross-Origin-Resource-Policy.
        for shot in shots:
            assert seen.get(shot) == 403 or "ERR_BLOCKED_BY_RESPONSE" in str(seen.get(shot)), (
                shot, seen)
        await asyncio.sleep(0.5)

        assert rest(daemon, "GET", "/api/campaigns").json() == campaigns_before
        trial = rest(daemon, "GET", f"/api/trials/{tid}").json()
        assert trial["state"] == "running", trial
        assert not trial["pause_requested"], trial

        # The dashboard's own origin: the e-stop goes through (and ends the trial).
        stop = await dashboard.evaluate(
            "fetch('/api/rig/stop', {method: 'POST', credentials: 'same-origin'})"
            ".then((r) => r.status)")
        assert stop == 200
        for _ in range(200):
            trial = rest(daemon, "GET", f"/api/trials/{tid}").json()
            if trial["state"] != "running":
                break
            await asyncio.sleep(0.05)
        assert trial["state"] == "aborted" and "e-stop" in trial["reason"], trial
    finally:
        async with httpx.AsyncClient(base_url=daemon.base_url, headers=daemon.auth,
                                     timeout=10) as c:
            state = (await c.get(f"/api/trials/{tid}")).json()["state"]
            if state in ("queued", "running", "paused"):
                await c.post(f"/api/trials/{tid}/abort")
            await c.post("/api/rig/reset")  # where the e-stop latches (a 404 where it does not)


async def test_the_dashboard_runs_under_its_csp(browser: Browser, daemon: DaemonProcess) -> None:
    """Without Playwright's CSP bypass: the policy blocks nothing the dashboard does (a
    violation is a console error), and the page streams frames."""
    console = Console()
    context = await browser.new_context(viewport={"width": 1600, "height": 1000})
    page = await context.new_page()
    console.attach(page)
    answer = await page.goto(f"{daemon.base_url}/?token={daemon.token}")
    assert answer is not None
    assert "script-src 'self'" in (await answer.all_headers())["content-security-policy"]
    for _ in range(300):  # page.evaluate is not subject to the page's CSP; polling is
        if await page.evaluate("window.cdmsense ? window.cdmsense.frames : 0") > 3:
            break
        await asyncio.sleep(0.05)
    else:
        raise AssertionError(f"no frames under the CSP; console: {console.errors}")
    await page.wait_for_timeout(1500)  # the panels' first requests
    assert console.errors == []
    await context.close()
