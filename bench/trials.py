"""The trial runner's own cost per step, and a whole default trial's wall time on the twin.

A default trial (section 2, 0..1440..0 by 10 steps, settle 0.5 s, 10 samples and 5 frames a
step: 289 rows per direction) runs on the digital twin in-process, sped up, through the real
RigLink, runner and SQLite store (WAL, synchronous=NORMAL, a commit per row). For every step the
runner records where the wall time went; the daemon's overhead is the step's time minus the
motion (MOVE until DONE), the settle and the wait for samples and frames: what is left is
averaging, building and committing the row, publishing progress and scheduling.

    .venv/bin/python bench/trials.py                 # one positive trial, 289 rows
    .venv/bin/python bench/trials.py --direction both --scale 50 --json

Targets: overhead p99 <= 5 ms; a 289-row trial in <= 30 s.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from cdmsense.bus import Hub
from cdmsense.clock import MonotonicClock
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.port import PortClosed
from cdmsense.sim.inprocess import running_inprocess_twin
from cdmsense.sim.params import TwinParams
from cdmsense.store import Store
from cdmsense.trials import RunnerConfig, TrialManager, TrialSpec
from cdmsense.trials.simdataset import TwinJointTruth

OVERHEAD_P99_TARGET_MS = 5.0
TRIAL_289_TARGET_S = 30.0


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


async def run(args: argparse.Namespace) -> dict[str, Any]:
    clock = MonotonicClock(args.scale)
    timing = LinkTiming(ping_interval_s=min(0.5, 0.5 / args.scale), backoff_initial_s=0.02,
                        backoff_max_s=0.2, hello_retry_s=0.1)
    spec = TrialSpec(section=args.section, direction=args.direction)
    with tempfile.TemporaryDirectory(prefix="cdmsense-bench-trials-") as tmp:
        params = TwinParams(seed=args.seed, watchdog_s=max(2.0, 0.2 * args.scale))
        async with running_inprocess_twin(params, clock,
                                          closed_error=PortClosed) as twin:
            link = RigLink(twin.opener, timing)
            link_task = asyncio.create_task(link.run(), name="bench-rig-link")
            store = Store.open(Path(tmp))
            hub = Hub()
            events = hub.subscribe(16)  # one slow dashboard client, as in the daemon
            camera = TwinJointTruth(twin.world, clock) if args.ground_truth == "world" else None
            manager = TrialManager(store, link, camera=camera, hub=hub, clock=clock,
                                   config=RunnerConfig(link_backoff_s=0.02))
            try:
                await link.wait_connected(10)
                await manager.start()
                t0 = time.perf_counter()
                record = manager.submit(spec)
                done = await manager.wait_trial(record.id, timeout_s=600)
                wall_s = time.perf_counter() - t0
                steps = list(manager.runner.timings)
                link_recoveries = link.counters.reconnects
            finally:
                events.close()
                await manager.stop()
                link_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await link_task
                store.close()
    overhead_ms = [s.overhead_s * 1e3 for s in steps]
    commit_ms = [s.commit_s * 1e3 for s in steps]
    rows_per_direction = spec.rows_per_direction
    per_289_s = wall_s / done.done_rows * rows_per_direction if done.done_rows else float("nan")
    return {
        "state": done.state, "reason": done.reason, "rows": done.done_rows,
        "direction": spec.direction, "scale": args.scale, "ground_truth": args.ground_truth,
        "wall_s": wall_s, "wall_per_289_rows_s": per_289_s,
        "step_ms_mean": statistics.fmean(s.total_s for s in steps) * 1e3,
        "move_ms_mean": statistics.fmean(s.move_s for s in steps) * 1e3,
        "settle_ms_mean": statistics.fmean(s.settle_s for s in steps) * 1e3,
        "acquire_ms_mean": statistics.fmean(s.acquire_s for s in steps) * 1e3,
        "overhead_ms_p50": _pct(overhead_ms, 50), "overhead_ms_p99": _pct(overhead_ms, 99),
        "overhead_ms_max": max(overhead_ms),
        "commit_ms_p50": _pct(commit_ms, 50), "commit_ms_p99": _pct(commit_ms, 99),
        "link_reconnects": link_recoveries,
        "targets": {"overhead_p99_ms": OVERHEAD_P99_TARGET_MS,
                    "trial_289_rows_s": TRIAL_289_TARGET_S},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scale", type=float, default=100.0,
                        help="twin clock speed-up (default 100: 1 s of rig time = 10 ms)")
    parser.add_argument("--direction", choices=["positive", "negative", "both"],
                        default="positive", help="default positive: one 289-row direction")
    parser.add_argument("--section", type=int, default=2, choices=range(1, 6))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ground-truth", choices=["world", "none"], default="world",
                        help="world: 5 frames a step from the twin; none: no camera")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    result = asyncio.run(run(args))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        ok_overhead = result["overhead_ms_p99"] <= OVERHEAD_P99_TARGET_MS
        ok_wall = result["wall_per_289_rows_s"] <= TRIAL_289_TARGET_S
        lines = [
            ("trial", f"{result['rows']} rows, {result['direction']}, {result['state']}", ""),
            ("twin speed-up", f"x{result['scale']:g} (ground truth: {result['ground_truth']})",
             ""),
            ("wall time", f"{result['wall_s']:.2f} s", ""),
            ("wall time per 289 rows", f"{result['wall_per_289_rows_s']:.2f} s",
             f"<= {TRIAL_289_TARGET_S:g} s  {'PASS' if ok_wall else 'FAIL'}"),
            ("step (mean)", f"{result['step_ms_mean']:.2f} ms", ""),
            ("  motion / settle / acquire", f"{result['move_ms_mean']:.2f} / "
             f"{result['settle_ms_mean']:.2f} / {result['acquire_ms_mean']:.2f} ms", ""),
            ("overhead p50", f"{result['overhead_ms_p50']:.3f} ms", ""),
            ("overhead p99", f"{result['overhead_ms_p99']:.3f} ms",
             f"<= {OVERHEAD_P99_TARGET_MS:g} ms  {'PASS' if ok_overhead else 'FAIL'}"),
            ("overhead max", f"{result['overhead_ms_max']:.3f} ms", ""),
            ("row commit p50 / p99", f"{result['commit_ms_p50']:.3f} / "
             f"{result['commit_ms_p99']:.3f} ms", ""),
            ("link reconnects", str(result["link_reconnects"]), ""),
        ]
        width = max(len(a) for a, _, _ in lines)
        vwidth = max(len(b) for _, b, _ in lines)
        print(f"{'measure':<{width}}  {'value':<{vwidth}}  target")
        print(f"{'-' * width}  {'-' * vwidth}  ------")
        for a, b, c in lines:
            print(f"{a:<{width}}  {b:<{vwidth}}  {c}")
    return 0 if result["state"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
