"""Soak: the real daemon on the twin at 200 Hz, 10 WebSocket clients, campaigns back to back.

Starts ``cdmsense serve --rig sim`` (a subprocess on a free port, the twin behind its pty), sets
the rig to 200 Hz (``POST /api/rig/rate``), connects WebSocket clients to ``/ws/shape`` (one
asyncio process, this one, beside the daemon) and submits small campaigns over REST one after
another for the whole run. Every ``--interval-s`` it samples the daemon's RSS, open file
descriptors and threads (``/proc/PID``; the daemon does not expose its asyncio task count) and
the clients' p99 latency (frame ``t`` to arrival, one host clock). At the end it prints a table
and a PASS/FAIL line, and writes a plot (matplotlib, Agg).

PASS: RSS and descriptors flat (growth < 5 % from the end of the warm-up to the end), every
campaign completed, and every client received frames throughout.

    .venv/bin/python bench/soak.py                 # 10 minutes, writes docs/img/soak.png
    .venv/bin/python bench/soak.py --minutes 1 --out /tmp/soak-smoke.png   # smoke
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import httpx  # noqa: E402
import websockets  # noqa: E402

from support.daemon import DaemonProcess, start_daemon  # noqa: E402

CAMPAIGN = {"label": "soak", "sections": [1, 2], "repeats": 1, "direction": "positive",
            "max_steps": 100, "increment": 10, "settle_s": 0.05, "samples_per_step": 5,
            "frames_per_step": 0}  # 2 trials x 21 rows


@dataclass
class Point:
    t_min: float
    rss_mb: float
    fds: int
    threads: int
    p99_ms: float
    frames_per_s: float
    campaigns_done: int
    rows: int


@dataclass
class Clients:
    latencies_ms: list[float] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    errors: int = 0


def proc_numbers(pid: int) -> tuple[float, int, int]:
    rss_kb = threads = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    return rss_kb / 1024, len(os.listdir(f"/proc/{pid}/fd")), threads


async def client(url: str, index: int, clients: Clients, stop: asyncio.Event) -> None:
    while not stop.is_set():
        try:
            async with websockets.connect(url, open_timeout=10, max_queue=64) as ws:
                while not stop.is_set():
                    with contextlib.suppress(TimeoutError):
                        message = await asyncio.wait_for(ws.recv(), 1.0)
                        now = time.time()
                        frame = json.loads(message)
                        clients.latencies_ms.append((now - float(frame["t"])) * 1000.0)
                        clients.frames[index] += 1
        except (OSError, websockets.exceptions.WebSocketException):
            clients.errors += 1
            await asyncio.sleep(0.5)


async def campaigns(http: httpx.AsyncClient, auth: dict[str, str], stop: asyncio.Event,
                    outcome: dict[str, Any]) -> None:
    while not stop.is_set():
        answer = await http.post("/api/campaigns", json=CAMPAIGN, headers=auth)
        answer.raise_for_status()
        cid = answer.json()["id"]
        while True:
            body = (await http.get(f"/api/campaigns/{cid}")).json()
            if body["state"] not in ("queued", "running", "paused"):
                break
            if stop.is_set():
                await http.post(f"/api/campaigns/{cid}/abort", headers=auth)
                return
            await asyncio.sleep(0.5)
        outcome["rows"] += body["progress"]["done"]
        if body["state"] == "completed":
            outcome["done"] += 1
        else:
            outcome["bad"].append(f"campaign {cid} {body['state']}: {body['reason']}")


async def soak(daemon: DaemonProcess, args: argparse.Namespace) -> list[Point]:
    pid = daemon.proc.pid
    ws_url = daemon.base_url.replace("http://", "ws://") + "/ws/shape"
    async with httpx.AsyncClient(base_url=daemon.base_url, timeout=30) as http:
        for _ in range(300):
            if (await http.get("/api/status")).json()["rig"]["connected"]:
                break
            await asyncio.sleep(0.1)
        else:
            raise RuntimeError("the rig never connected")
        (await http.post("/api/rig/rate", json={"hz": args.rate},
                         headers=daemon.auth)).raise_for_status()
        stop = asyncio.Event()
        clients = Clients(frames=[0] * args.clients)
        outcome: dict[str, Any] = {"done": 0, "rows": 0, "bad": []}
        tasks = [asyncio.create_task(client(ws_url, i, clients, stop))
                 for i in range(args.clients)]
        tasks.append(asyncio.create_task(campaigns(http, daemon.auth, stop, outcome)))
        points: list[Point] = []
        t0 = time.monotonic()
        end = t0 + args.minutes * 60.0
        last_frames = 0
        stalled_clients: set[int] = set()
        last_per_client: list[int] | None = None
        try:
            while (now := time.monotonic()) < end:
                await asyncio.sleep(min(args.interval_s, max(0.0, end - now)))
                if daemon.proc.poll() is not None:
                    raise RuntimeError(f"the daemon exited:\n{daemon.log_text()[-3000:]}")
                rss, fds, threads = proc_numbers(pid)
                lat, clients.latencies_ms = clients.latencies_ms, []
                frames = sum(clients.frames)
                p99 = statistics.quantiles(lat, n=100)[98] if len(lat) >= 100 else float("nan")
                points.append(Point((time.monotonic() - t0) / 60.0, rss, fds, threads, p99,
                                    (frames - last_frames) / args.interval_s, outcome["done"],
                                    outcome["rows"]))
                per_client = list(clients.frames)
                if last_per_client is not None:
                    stalled_clients |= {i for i, (a, b) in enumerate(
                        zip(last_per_client, per_client, strict=True)) if a == b}
                last_per_client = per_client
                last_frames = frames
                print(f"  {points[-1].t_min:6.2f} min  RSS {rss:7.1f} MB  fds {fds:4d}  "
                      f"threads {threads:3d}  p99 {p99:7.2f} ms  "
                      f"{points[-1].frames_per_s:7.0f} frames/s  "
                      f"campaigns {outcome['done']}", flush=True)
        finally:
            stop.set()
            await asyncio.wait(tasks, timeout=15)
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        status = (await http.get("/api/status")).json()
    args._outcome = outcome
    args._stalled = stalled_clients
    args._client_errors = clients.errors
    args._counters = status["rig"]["counters"]
    return points


def growth(points: list[Point], warmup_min: float, attr: str) -> tuple[float, float, float]:
    """Median over the first minute after warm-up and over the last minute; growth in %."""
    after = [p for p in points if p.t_min >= warmup_min]
    if len(after) < 2:
        after = points
    span = max(1, len([p for p in after if p.t_min < after[0].t_min + 1.0]))
    first = statistics.median(getattr(p, attr) for p in after[:span])
    last = statistics.median(getattr(p, attr) for p in after[-span:])
    return first, last, 100.0 * (last - first) / first if first else 0.0


def plot(points: list[Point], warmup_min: float, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [p.t_min for p in points]
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    series = [("RSS (MB)", [p.rss_mb for p in points]),
              ("open descriptors", [p.fds for p in points]),
              ("threads", [p.threads for p in points]),
              ("client p99 latency (ms)", [p.p99_ms for p in points])]
    for ax, (label, values) in zip(axes, series, strict=True):
        ax.plot(t, values, marker=".", lw=1)
        ax.axvspan(0, warmup_min, color="0.9", label="warm-up")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if label.startswith(("RSS", "open", "threads")):
            lo, hi = min(values), max(values)
            pad = max(1.0, 0.1 * hi)
            ax.set_ylim(max(0.0, lo - pad), hi + pad)
    axes[0].legend(loc="lower right")
    axes[-1].set_xlabel("minutes")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="how long (default 10)")
    parser.add_argument("--clients", type=int, default=10, help="WebSocket clients (10)")
    parser.add_argument("--rate", type=int, default=200, help="rig sample rate, Hz (200)")
    parser.add_argument("--interval-s", type=float, default=5.0,
                        help="seconds between samples of the daemon (5)")
    parser.add_argument("--warmup-min", type=float, default=None,
                        help="minutes of warm-up excluded from the growth check "
                             "(default: 20 %% of the run, at most 2)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "soak.png",
                        help="the plot (PNG)")
    args = parser.parse_args()
    if not 0 < args.minutes <= 24 * 60 or not 1 <= args.clients <= 100:
        parser.error("--minutes in (0, 1440], --clients in 1..100")
    warmup = args.warmup_min if args.warmup_min is not None else min(2.0, 0.2 * args.minutes)
    with tempfile.TemporaryDirectory(prefix="cdmsense-soak-") as tmp:
        daemon = start_daemon(Path(tmp), "--rig", "sim", "--sample-rate", str(args.rate),
                              "--log-level", "warning")
        try:
            print(f"soak: daemon pid {daemon.proc.pid} at {daemon.base_url}, {args.rate} Hz, "
                  f"{args.clients} clients, {args.minutes:g} min (warm-up {warmup:g} min)",
                  flush=True)
            points = asyncio.run(soak(daemon, args))
        finally:
            code = daemon.stop()
    outcome = args._outcome
    rss = growth(points, warmup, "rss_mb")
    fds = growth(points, warmup, "fds")
    thr = growth(points, warmup, "threads")
    p99s = [p.p99_ms for p in points if p.t_min >= warmup and p.p99_ms == p.p99_ms]
    print()
    print(f"{'quantity':<24}{'after warm-up':>15}{'at the end':>12}{'growth':>10}")
    print(f"{'RSS (MB)':<24}{rss[0]:>15.1f}{rss[1]:>12.1f}{rss[2]:>9.1f}%")
    print(f"{'open descriptors':<24}{fds[0]:>15.0f}{fds[1]:>12.0f}{fds[2]:>9.1f}%")
    print(f"{'threads':<24}{thr[0]:>15.0f}{thr[1]:>12.0f}{thr[2]:>9.1f}%")
    if p99s:
        print(f"{'client p99 (ms)':<24}{'median':>15} {statistics.median(p99s):>11.2f}"
              f"{'max':>6} {max(p99s):.2f}")
    print(f"campaigns completed: {outcome['done']} ({outcome['rows']} rows); "
          f"not completed: {len(outcome['bad'])}; client reconnects: {args._client_errors}; "
          f"daemon exit code {code}")
    c = args._counters
    print(f"rig counters: samples {c['samples']}, seq gaps {c['seq_gaps']} "
          f"({c['samples_missed']} missed), bad CRC {c['bad_crc']}, "
          f"unparseable {c['unparseable']}, reconnects {c['reconnects']}")
    problems = []
    if rss[2] >= 5.0:
        problems.append(f"RSS grew {rss[2]:.1f} %")
    if fds[2] >= 5.0:
        problems.append(f"descriptors grew {fds[2]:.1f} %")
    if outcome["bad"]:
        problems.append("; ".join(outcome["bad"][:3]))
    if outcome["done"] == 0:
        problems.append("no campaign completed")
    if args._stalled:
        problems.append(f"clients {sorted(args._stalled)} went an interval without a frame")
    title = (f"soak: {args.minutes:g} min, {args.rate} Hz, {args.clients} clients, "
             f"{outcome['done']} campaigns — {'PASS' if not problems else 'FAIL'}")
    plot(points, warmup, args.out, title)
    print(f"plot: {args.out}")
    print("PASS" if not problems else f"FAIL: {'; '.join(problems)}")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
