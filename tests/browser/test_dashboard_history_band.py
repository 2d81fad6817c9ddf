"""The dashboard draws the history model's 90 % band (issue 15 item 4), headless Chromium, real
daemon started with ``--model models/history.onnx --camera none``: the section's joint gets a
circle of the radius models/history.json carries, and the table shows it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from playwright.async_api import Browser

from cdmsense.config import Settings
from cdmsense.estimator.intervals import radii_of
from support.browser import REPO, Console, open_dashboard, r90_cells, rest, rig_ready
from support.daemon import FAST_TWIN, running_daemon, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

MODEL = REPO / "models" / "history.onnx"
SECTION_2 = round(Settings().section_depths_mm[1] / Settings().mm_per_count)


async def test_the_history_models_band_is_drawn(browser: Browser, tmp_path: Path) -> None:
    radii = radii_of(json.loads(MODEL.with_suffix(".json").read_text()), "history")
    assert radii is not None and radii[1] is not None
    want = round(radii[1], 3)
    # A 10x twin (FAST_TWIN): the slide to section 2 was most of the wait; what is checked is
    # the band drawn.
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none",
                        "--model", str(MODEL), env=FAST_TWIN) as daemon:
        assert wait_until(lambda: rig_ready(daemon), 15), daemon.log_text()
        slid = rest(daemon, "POST", "/api/rig/slide",
                    json={"side": "B", "target": SECTION_2, "wait": True})
        assert slid.status_code == 200, slid.text
        console = Console()
        page = await open_dashboard(browser, daemon, console)
        await page.wait_for_function(
            "(() => { const b = window.cdmsense.shapeView.drawn.band;"
            " return b !== null && b.circles.some((c) => c.n === 2); })()", timeout=20000)
        band = await page.evaluate("window.cdmsense.shapeView.drawn.band")
        two = next(c for c in band["circles"] if c["n"] == 2)
        assert two["r90_mm"] == pytest.approx(want, abs=1e-6)
        assert two["radius_px"] == pytest.approx(want * band["px_per_mm"], rel=1e-3)
        cells = await r90_cells(page, (2,))
        assert f"± {want:.2f}" in cells, cells
        assert console.errors == []
