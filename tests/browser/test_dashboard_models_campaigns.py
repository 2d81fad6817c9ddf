"""From the browser, through the real daemon: upload a model and activate it (its Table I with
intervals and its figures shown), run a 2-section campaign from the form and download its
archive, and read the API docs with the network blocked. Screenshots of the campaign form and
the models panel go to docs/img/ with CDMSENSE_UPDATE_DOCS=1."""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from playwright.async_api import Browser, Page, Route

from support.browser import DOCS_IMG, REPO, Console, open_dashboard, posted, rest
from support.daemon import FAST_TWIN, DaemonProcess, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]
# The module's daemon (tests/browser/conftest.py) on a 10x twin: nothing here is about how
# long the rig takes, and the campaign's rack slides to sections 2 and 4 were most of its time.
DAEMON_ENV = FAST_TWIN


def shots_dir(tmp_path: Path) -> Path:
    # Refreshed only on request, so a plain test run leaves the work tree clean.
    shots = DOCS_IMG if os.environ.get("CDMSENSE_UPDATE_DOCS") == "1" else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    return shots


async def test_upload_a_model_and_activate_it(browser: Browser, daemon: DaemonProcess,
                                              tmp_path: Path) -> None:
    # A model as `cdmsense train` writes it: the shipped fast network under a name of its own.
    build = tmp_path / "build"
    build.mkdir()
    shipped = REPO / "models"
    for suffix in ("onnx", "json", "fig6.png", "fig7.png", "fig8.png"):
        (build / f"lab-fast.{suffix}").write_bytes((shipped / f"fast.{suffix}").read_bytes())
    console = Console()
    page = await open_dashboard(browser, daemon, console, viewport={"width": 1600, "height": 1400})
    form = "#model-upload"
    await page.set_input_files(f"{form} input[name=onnx]", str(build / "lab-fast.onnx"))
    await page.set_input_files(f"{form} input[name=sidecar]", str(build / "lab-fast.json"))
    for fig in ("fig6", "fig7", "fig8"):
        await page.set_input_files(f"{form} input[name={fig}]", str(build / f"lab-fast.{fig}.png"))
    assert await page.locator(f"{form} input[name=activate]").is_checked()
    async with page.expect_response(lambda r: r.url.endswith("/api/models")
                                    and r.request.method == "POST") as answer:
        await page.click("#model-upload-submit")
    response = await answer.value
    assert response.status == 201, await response.text()
    await page.wait_for_function(
        "document.querySelector('#models-msg').textContent.includes('lab-fast installed')",
        timeout=30000)
    # Active in the daemon, and the dashboard says so.
    assert rest(daemon, "GET", "/api/models").json()["active"] == "lab-fast"
    row = page.locator('#models-table tr[data-model="lab-fast"]')
    await row.locator("text=active").wait_for(timeout=10000)
    assert "data dir" in (await row.inner_text())
    await page.wait_for_function(
        "document.querySelector('#badge-model').textContent.includes('lab-fast')", timeout=15000)
    # Its Table I with 95 % intervals, what it was trained on, and its three figures loaded.
    table = await page.locator("#table1").inner_text()
    assert "95 % CI mm" in table and "[" in table and "test trials" in table
    assert "45 trials" in await page.locator("#model-data").inner_text()
    figures = page.locator("#model-figures img")
    assert await figures.count() == 3
    await page.wait_for_function(
        "[...document.querySelectorAll('#model-figures img')]"
        ".every(i => i.complete && i.naturalWidth > 100)", timeout=15000)
    shot = shots_dir(tmp_path) / "models-panel.png"
    await page.locator("#panel-models").screenshot(path=str(shot))
    # A figure enlarges in a dialog, at full size.
    await page.click('#model-figures [data-figure="fig8"]')
    await page.wait_for_selector("#figure-dialog[open]", timeout=5000)
    await page.wait_for_function(
        "(i => i.complete && i.naturalWidth > 500)(document.querySelector('#figure-img'))")
    # The STOP button stays clickable above it (a modal dialog made the page, STOP with it,
    # inert for as long as a figure was enlarged).
    await page.click("#estop", timeout=3000)
    assert wait_until(lambda: rest(daemon, "GET", "/api/status").json()["estop"]["state"]
                      == "estopped", 5)
    assert rest(daemon, "POST", "/api/rig/reset").status_code == 200
    await page.click("#figure-dialog button")
    # Switch back to the shipped model from its row; the upload stays listed.
    async with posted(page, "/api/models/fast/activate"):
        await page.click('#models-table [data-activate="fast"]')
    await page.wait_for_function(
        "document.querySelector('#models-table tr[data-model=\"fast\"]')"
        ".textContent.includes('active')", timeout=10000)
    assert rest(daemon, "GET", "/api/models").json()["active"] == "fast"
    assert console.errors == [], console.errors


async def test_a_bad_upload_says_why_in_the_panel(browser: Browser, daemon: DaemonProcess,
                                                  tmp_path: Path) -> None:
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not a model")
    sidecar = tmp_path / "broken.json"
    sidecar.write_text(json.dumps({"format": "cdmsense-model/1"}))
    page = await open_dashboard(browser, daemon)
    await page.set_input_files("#model-upload input[name=onnx]", str(broken))
    await page.set_input_files("#model-upload input[name=sidecar]", str(sidecar))
    await page.click("#model-upload-submit")
    await page.wait_for_function(
        "document.querySelector('#models-msg').textContent.includes('(422)')", timeout=15000)
    assert "sidecar" in await page.locator("#models-msg").inner_text()
    names = [m["name"] for m in rest(daemon, "GET", "/api/models").json()["models"]]
    assert "broken" not in names


async def fill_campaign(page: Page) -> None:
    form = "#campaign-form"
    for section in ("1", "3", "5"):
        await page.uncheck(f'{form} input[name=sections][value="{section}"]')
    await page.select_option(f"{form} select[name=direction]", "positive")
    for name, value in (("repeats", "1"), ("max_steps", "50"), ("increment", "10"),
                        ("settle_s", "0"), ("samples_per_step", "2"), ("frames_per_step", "0"),
                        ("label", "browser two sections")):
        await page.fill(f"{form} [name={name}]", value)
    await page.fill(f"{form} textarea[name=notes]", "sections 2 and 4, one pass")


async def test_a_two_section_campaign_from_the_form_and_its_archive(
        browser: Browser, daemon: DaemonProcess, tmp_path: Path) -> None:
    page = await open_dashboard(browser, daemon, viewport={"width": 1600, "height": 1400},
                                accept_downloads=True)
    await page.wait_for_function(
        "document.querySelector('#campaign-plan').textContent.includes('15 trials')",
        timeout=10000)  # the paper's defaults first
    await fill_campaign(page)
    # The plan follows the form: 2 trials of 11 rows (0..50..0 by 10), and an ETA.
    await page.wait_for_function(
        "document.querySelector('#campaign-plan').textContent"
        ".includes('2 trials (sections 2, 4) · 22 rows')", timeout=10000)
    plan = await page.locator("#campaign-plan").inner_text()
    assert "ETA" in plan and "s a step" in plan
    await page.locator("#panel-campaign").screenshot(
        path=str(shots_dir(tmp_path) / "campaign-form.png"))
    async with page.expect_response(lambda r: r.url.endswith("/api/campaigns")
                                    and r.request.method == "POST") as answer:
        await page.click("#campaign-start")
    response = await answer.value
    assert response.status == 201, await response.text()
    campaign = await response.json()
    assert campaign["progress"]["trials_total"] == 2 and campaign["spec"]["notes"]
    await page.wait_for_selector("#campaign-state.completed", timeout=120000)
    progress = await page.locator("#campaign-progress-text").inner_text()
    assert "2 / 2 trials · 22 / 22 rows" in progress
    async with page.expect_download() as download_info:
        await page.click("#campaign-archive")
    download = await download_info.value
    name = download.suggested_filename
    assert name.startswith(f"cdmsense-campaign-{campaign['id']}-browser-two-sections-"), name
    saved = tmp_path / name
    await download.save_as(saved)
    with zipfile.ZipFile(io.BytesIO(saved.read_bytes())) as zf:
        manifest = json.loads(zf.read("manifest.json"))
        papers = [n for n in zf.namelist() if n.startswith("paper/")]
    assert [t["section"] for t in manifest["trials"]] == [2, 4]
    assert manifest["complete"] is True and manifest["total_rows"] == 22 and len(papers) == 2
    assert manifest["campaign"]["spec"]["notes"] == "sections 2 and 4, one pass"


async def test_the_api_docs_render_with_the_network_blocked(browser: Browser,
                                                            daemon: DaemonProcess) -> None:
    # Everything but the daemon itself is cut off; the pages keep their own CSP (no bypass).
    ctx = await browser.new_context()
    outside: list[str] = []
    own = urlsplit(daemon.base_url).netloc

    async def only_the_daemon(route: Route) -> None:
        if urlsplit(route.request.url).netloc == own:
            await route.continue_()
        else:
            outside.append(route.request.url)
            await route.abort("internetdisconnected")

    await ctx.route("**/*", only_the_daemon)
    page = await ctx.new_page()
    console = Console()
    console.attach(page)
    await page.goto(f"{daemon.base_url}/docs")
    await page.wait_for_selector(".swagger-ui .opblock", timeout=30000)
    assert await page.locator(".swagger-ui .opblock").count() > 30
    assert "CDMSense" in await page.locator(".swagger-ui .title").inner_text()
    upload = page.locator('.opblock-post:has([data-path="/api/models"])')
    assert await upload.count() >= 1
    # Trying a route from the page works too (the docs call the daemon itself).
    await page.click('.opblock-get:has([data-path="/api/health"]) .opblock-summary')
    await page.click(".opblock.is-open .try-out__btn")
    await page.click(".opblock.is-open .execute")
    status = page.locator(".opblock.is-open .live-responses-table tbody .response-col_status")
    await status.first.wait_for(timeout=15000)
    assert "200" in await status.first.inner_text()
    assert outside == [], outside
    assert console.errors == [], console.errors
    await ctx.close()
