"""The dashboard left open: its JS heap, DOM nodes and event listeners over minutes of streaming.

Starts ``cdmsense serve --rig sim`` (a subprocess on a free port, the twin), opens the dashboard
in headless Chromium as an operator does (the printed URL), sets the rig to ``--rate-hz`` and
then, every ``--interval-s``, forces a garbage collection (CDP ``HeapProfiler.collectGarbage``)
and reads the page's ``Performance.getMetrics``: used JS heap, DOM nodes, event listeners,
documents, plus the frames the page received. An unbounded array, listener or DOM growth shows
as a column that keeps climbing after the first minute; the last line compares the end of the
run with the one-minute mark.

    .venv/bin/python bench/dashboard_heap.py                    # 5 minutes at 200 Hz
    .venv/bin/python bench/dashboard_heap.py --minutes 1 --interval-s 15   # smoke
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import httpx  # noqa: E402
from playwright.async_api import async_playwright  # noqa: E402

from support.browser import CHROMIUM, CHROMIUM_ARGS, rig_ready  # noqa: E402
from support.daemon import running_daemon, wait_until  # noqa: E402

METRICS = ("JSHeapUsedSize", "Nodes", "JSEventListeners", "Documents")


async def measure(minutes: float, interval_s: float, rate_hz: int) -> int:
    with tempfile.TemporaryDirectory() as tmp, running_daemon(Path(tmp), "--rig", "sim") as d:
        if not wait_until(lambda: rig_ready(d), 20):
            print(d.log_text(), file=sys.stderr)
            return 1
        async with httpx.AsyncClient(timeout=10) as client:
            (await client.post(d.base_url + "/api/rig/rate", json={"hz": rate_hz},
                               headers=d.auth)).raise_for_status()
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            ctx = await browser.new_context(viewport={"width": 1600, "height": 1000},
                                            bypass_csp=True)
            page = await ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            await page.goto(f"{d.base_url}/?token={d.token}")
            await page.wait_for_function("window.cdmsense && window.cdmsense.frames > 3",
                                         timeout=20000)
            cdp = await ctx.new_cdp_session(page)
            await cdp.send("Performance.enable")
            print(f"dashboard left open, rig at {rate_hz} Hz, GC before each sample; "
                  f"{minutes:g} min, every {interval_s:g} s")
            print(f"{'t s':>6} {'heap MB':>8} {'nodes':>7} {'listeners':>9} {'docs':>5} "
                  f"{'frames':>8}")
            start = time.monotonic()
            rows: list[tuple[float, dict[str, float]]] = []
            while True:
                await asyncio.sleep(interval_s)
                await cdp.send("HeapProfiler.collectGarbage")
                raw = await cdp.send("Performance.getMetrics")
                m = {x["name"]: x["value"] for x in raw["metrics"] if x["name"] in METRICS}
                t = time.monotonic() - start
                frames = await page.evaluate("window.cdmsense.frames")
                rows.append((t, m))
                print(f"{t:6.0f} {m['JSHeapUsedSize'] / 1e6:8.2f} {m['Nodes']:7.0f} "
                      f"{m['JSEventListeners']:9.0f} {m['Documents']:5.0f} {frames:8d}",
                      flush=True)
                if t >= minutes * 60:
                    break
            t_1, at_1 = min(rows, key=lambda r: abs(r[0] - 60))
            t_end, end = rows[-1]
            print(f"from {t_1:.0f} s to {t_end:.0f} s: heap "
                  f"{at_1['JSHeapUsedSize'] / 1e6:.2f} -> {end['JSHeapUsedSize'] / 1e6:.2f} MB, "
                  f"nodes {at_1['Nodes']:.0f} -> {end['Nodes']:.0f}, "
                  f"listeners {at_1['JSEventListeners']:.0f} -> {end['JSEventListeners']:.0f}; "
                  f"page errors: {len(errors)}")
            await browser.close()
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0, help="how long to stream (min)")
    ap.add_argument("--interval-s", type=float, default=30.0, help="between samples (s)")
    ap.add_argument("--rate-hz", type=int, default=200, help="the rig's sample rate (Hz)")
    args = ap.parse_args()
    return asyncio.run(measure(args.minutes, args.interval_s, args.rate_hz))


if __name__ == "__main__":
    sys.exit(main())
