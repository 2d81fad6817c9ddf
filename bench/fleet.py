"""The lab under load: 10 daemons on the twin, one nats-server, one hub, on this machine.

Two phases of ``--seconds`` each, with the same load: every rig runs a long campaign (trials of
21 rows back to back) while the phase is measured.

1. baseline: the daemons without ``--nats`` (the cost of a rig on its own);
2. fleet: the same daemons with ``--nats`` and a ``cdmsense hub`` watching them all.

It prints, and writes as JSON (``--report``): CPU per rig in each phase (``/proc/PID/stat``,
percent of one core, mean and max over the rigs) and their ratio; the nats-server's and the
hub's CPU; the events the hub received and their latency from the rig (the forwarder taking an
event from the daemon's hub) to the hub (its JetStream consumer handing it over), p50 and p99,
one host clock. ``--table`` prints the markdown table docs/fleet.md quotes from a report.

    .venv/bin/python bench/fleet.py --rigs 10 --seconds 30 --report bench/reports/fleet.json
    .venv/bin/python bench/fleet.py --table bench/reports/fleet.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import httpx  # noqa: E402

from support.daemon import DaemonProcess, start_daemon  # noqa: E402
from support.lab import start_hub  # noqa: E402
from support.nats_server import NatsServer, free_port  # noqa: E402

LOAD = {"label": "bench", "sections": [1, 2, 3, 4, 5], "repeats": 20, "direction": "positive",
        "max_steps": 100, "increment": 10, "settle_s": 0.05, "samples_per_step": 2,
        "frames_per_step": 0}  # 100 trials x 21 rows: longer than any phase
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime, stime


def start_rigs(root: Path, n: int, nats_url: str | None) -> list[DaemonProcess]:
    def one(i: int) -> DaemonProcess:
        extra = ["--nats", nats_url, "--rig-id", f"bench-{i:02d}"] if nats_url else []
        return start_daemon(root / f"rig-{i:02d}", "--rig", "sim", *extra,
                            startup_timeout_s=120)

    with ThreadPoolExecutor(4) as pool:
        return list(pool.map(one, range(n)))


def load_and_measure(rigs: list[DaemonProcess], seconds: float,
                     others: dict[str, int]) -> dict[str, Any]:
    for rig in rigs:
        with rig.client() as client:
            deadline = time.monotonic() + 60
            while not client.get("/api/status").json()["rig"]["connected"]:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"rig on {rig.base_url} never connected")
                time.sleep(0.2)
            answer = client.post("/api/campaigns", json=LOAD, headers=rig.auth)
            answer.raise_for_status()
    time.sleep(3.0)  # every rig into its first trial
    pids = {f"rig{i}": r.proc.pid for i, r in enumerate(rigs)} | others
    start = {k: cpu_seconds(p) for k, p in pids.items()}
    t0 = time.monotonic()
    time.sleep(seconds)
    elapsed = time.monotonic() - t0
    used = {k: 100.0 * (cpu_seconds(p) - start[k]) / elapsed for k, p in pids.items()}
    rows = 0
    for rig in rigs:
        with rig.client() as client:
            rows += sum(t["progress"]["done"] for t in client.get("/api/trials").json())
    per_rig = [v for k, v in used.items() if k.startswith("rig")]
    return {"cpu_per_rig_pct": {"mean": round(statistics.fmean(per_rig), 2),
                                "max": round(max(per_rig), 2),
                                "min": round(min(per_rig), 2)},
            "others_cpu_pct": {k: round(v, 2) for k, v in used.items()
                               if not k.startswith("rig")},
            "rows_committed": rows, "seconds": round(elapsed, 1)}


def stop_all(processes: list[DaemonProcess]) -> None:
    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda p: p.stop(), processes))


def run(n: int, seconds: float) -> dict[str, Any]:
    report: dict[str, Any] = {
        "command": f".venv/bin/python bench/fleet.py --rigs {n} --seconds {seconds:g}",
        "rigs": n, "cpus": os.cpu_count(), "load": LOAD,
    }
    with tempfile.TemporaryDirectory(prefix="cdmsense-bench-fleet-") as tmp:
        root = Path(tmp)
        print(f"baseline: {n} daemons without NATS ...", flush=True)
        rigs = start_rigs(root / "baseline", n, None)
        try:
            report["baseline"] = load_and_measure(rigs, seconds, {})
        finally:
            stop_all(rigs)
        server = NatsServer(root / "nats", free_port())
        server.start()
        assert server.proc is not None
        hub = start_hub(root / "hub", server.url)
        try:
            print(f"fleet: {n} daemons on NATS with a hub ...", flush=True)
            rigs = start_rigs(root / "fleet", n, server.url)
            try:
                measured = load_and_measure(rigs, seconds, {"nats-server": server.proc.pid,
                                                            "hub": hub.proc.pid})
                with httpx.Client(base_url=hub.base_url, timeout=10) as client:
                    stats = client.get("/api/stats").json()
                    live = sum(r["presence"] == "live" for r in client.get("/api/rigs").json())
                measured.update(events=stats["events"], rigs_live_on_hub=live,
                                duplicates_dropped=stats["duplicates_dropped"],
                                latency_ms=stats["event_latency_ms"])
                report["fleet"] = measured
            finally:
                stop_all(rigs)
        finally:
            hub.stop()
            server.stop()
    base = report["baseline"]["cpu_per_rig_pct"]["mean"]
    report["cpu_ratio_fleet_to_baseline"] = round(
        report["fleet"]["cpu_per_rig_pct"]["mean"] / base, 3) if base else None
    return report


def render_table(report: dict[str, Any]) -> str:
    """The markdown table of docs/fleet.md, from a report."""
    b, f = report["baseline"], report["fleet"]
    lat = f["latency_ms"]
    rows = [
        ("rigs (daemons on the twin, 20 Hz, a campaign each)", f"{report['rigs']}",
         f"{report['rigs']} (live on the hub: {f['rigs_live_on_hub']})"),
        ("CPU per rig, mean (max), % of one core", f"{b['cpu_per_rig_pct']['mean']} "
         f"({b['cpu_per_rig_pct']['max']})", f"{f['cpu_per_rig_pct']['mean']} "
         f"({f['cpu_per_rig_pct']['max']})"),
        ("CPU per rig, fleet / baseline", "1", f"{report['cpu_ratio_fleet_to_baseline']}"),
        ("nats-server CPU, % of one core", "—", f"{f['others_cpu_pct']['nats-server']}"),
        ("hub CPU, % of one core", "—", f"{f['others_cpu_pct']['hub']}"),
        ("rows committed in the window (all rigs)", f"{b['rows_committed']}",
         f"{f['rows_committed']}"),
        ("events received by the hub (duplicates dropped)", "—",
         f"{f['events']} ({f['duplicates_dropped']})"),
        ("event latency rig → hub, p50 / p99 / max, ms", "—",
         f"{lat['p50']} / {lat['p99']} / {round(lat['max'], 2)} (n = {lat['n']})"),
    ]
    out = [f"Measured with `{report['command']}` on this {report['cpus']}-core machine, "
           f"{b['seconds']:g} s per phase:", "",
           "| | baseline (no NATS) | fleet (NATS + hub) |", "|---|---|---|"]
    out += [f"| {a} | {b_} | {c} |" for a, b_, c in rows]
    return "\n".join(out) + "\n"


async def one_process(events_n: int) -> dict[str, Any]:
    """The forwarder and the hub's Lab in one process on a real nats-server: the path's own
    latency, without other processes' event loops in the way."""
    import asyncio

    from cdmsense.bus import Hub
    from cdmsense.fleet.connection import NatsAccess, NatsLink
    from cdmsense.fleet.events import EventForwarder
    from cdmsense.hub.lab import Lab

    with tempfile.TemporaryDirectory(prefix="cdmsense-bench-fleet-") as tmp:
        server = NatsServer(Path(tmp), free_port())
        server.start()
        try:
            access = NatsAccess.from_options(server.url)
            lab = Lab(access)
            hub_task = asyncio.create_task(lab.run())
            await asyncio.wait_for(lab.ready.wait(), 30)
            events = EventForwarder("bench", "boot", Hub())
            events.attach()
            link = NatsLink(access, "bench rig")
            client = await link.connect()
            tasks = [asyncio.create_task(events.drain()),
                     asyncio.create_task(events.send(link, client.jetstream()))]
            for i in range(events_n):
                events.hub.publish("trial.state", {"trial_id": i, "state": "running"})
                await asyncio.sleep(0.01)
            for _ in range(200):  # up to 10 s for the last ones to arrive (polled: a bench)
                if lab.events_received >= events_n:
                    break
                await asyncio.sleep(0.05)
            stats = lab.stats()
            for task in [*tasks, hub_task]:
                task.cancel()
            await asyncio.gather(*tasks, hub_task, return_exceptions=True)
            await link.close()
            return {"events": events_n, "latency_ms": stats["event_latency_ms"]}
        finally:
            server.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rigs", type=int, default=10,
                        help="daemons on the twin, each running a campaign (default: 10)")
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="length of each phase (baseline, then fleet), s (default: 30)")
    parser.add_argument("--report", type=Path, help="write the report JSON here")
    parser.add_argument("--table", type=Path, help="print the docs table of this report")
    parser.add_argument("--one-process", type=int, metavar="EVENTS",
                        help="only the forwarder and the hub in one process: EVENTS events")
    args = parser.parse_args()
    if args.one_process:
        import asyncio

        print(json.dumps(asyncio.run(one_process(args.one_process)), indent=2))
        return
    if args.table is not None:
        print(render_table(json.loads(args.table.read_text())), end="")
        return
    report = run(args.rigs, args.seconds)
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    print()
    print(render_table(report), end="")


if __name__ == "__main__":
    main()
