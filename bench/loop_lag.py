"""How long the daemon's one event loop is held: by the twin's load solve, and by a big campaign.

A 1 ms sleeper runs on the loop and records how late each wake-up is (its overshoot): that is
the time something else held the loop. Two workloads, each measured the way the daemon runs it:

``twin``: the twin behind a real pty (``build_pty_twin``, as ``cdmsense serve --rig sim``
builds it, realistic profile), the daemon's rig link opening it with pyserial-asyncio, and
actuator A swept 0..1440..0 steps (on the clock, ``--scale``) three times: with no load, with
``--obstacle 40,80,12`` (the body pushes into a block: S-shapes), and with a 0.5 N tip load.
Besides the loop's lag it prints the load solve's own duration per call (ms), the firmware
driver's step (one poll of the twin: every substep's solve up to the clock's now), and the CPU
time the loop's own thread spent in each poll (0 when the poll ran in the driver's worker):
the one figure here that a loaded machine does not inflate.

``idle``: the sleeper alone first, the machine's own noise under every figure.

On Linux each lag is also given less the time the loop's thread waited for a CPU meanwhile
(``/proc/thread-self/schedstat``): "beyond the run queue", the part other processes on a
loaded machine did not cause (the GIL held by another thread, a garbage collection, the loop's
own work). On a shared 2-core machine at ``nice 19`` many of the plain lag's maxima are the run
queue. Every part also counts the garbage collections and their lengths (each holds the GIL);
the daemon's heap is frozen once it is built, as ``cdmsense serve`` does (``loop_policy.py``),
unless ``--baseline``.

``solve``: the load solve alone, no loop: a twin world on a manual clock swept the same way, the
CPU time of each solve and of each 10 ms advance (with the obstacle, with the tip load).

``campaign``: the daemon's app (``build_services`` + ``create_app``, as ``cdmsense serve``,
without the rig's tasks) in the loop, and one ``POST /api/campaigns`` of 50 depths x 20 repeats
(1000 trials) through httpx's ASGI transport; lag while the request is served, and its wall
time, and ``GET /api/status`` with up to 1000 x ``--repeats`` queued; then, on a fresh data
directory with 50 x ``--reads-repeats`` trials queued, the reads.

``reads`` (alone with ``--part reads``; part of ``campaign``): what a dashboard and a script read
with that campaign queued and one trial of ``--long-rows`` rows stored: the status, the
campaign, the campaign list, the queue, the trial list (whole and one page), a queued trial
and its events, the campaign's events, the long trial, its rows page and its CSV. Each
``--read-times`` times: the loop's lag while served (max), the GET's wall time (median) and
the longest garbage collection meanwhile (it holds the GIL: the loop waits for it).

    .venv/bin/python bench/loop_lag.py                    # both parts, a table
    .venv/bin/python bench/loop_lag.py --part twin --json
    .venv/bin/python bench/loop_lag.py --part reads
    PYTHONPATH=/path/to/other/checkout/daemon .venv/bin/python bench/loop_lag.py --baseline
        # the baseline: code from before loop_policy.py (no heap freeze)

Targets (the daemon's promise "nothing blocks the loop"): lag p99 <= 5 ms, max <= 20 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import functools
import json
import os
import sys
import tempfile
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

# What cdmsense serve does once the daemon is built (loop_policy.py); --baseline: not (the
# heap left as it was: code without loop_policy.py).
FREEZE_HEAP = True
LAG_P99_TARGET_MS = 5.0
LAG_MAX_TARGET_MS = 20.0
PERIOD_S = 0.001
TOKEN = "loop-lag-bench-token-0123456789"


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def _summary(values_ms: list[float]) -> dict[str, float]:
    return {"n": len(values_ms), "p50_ms": _pct(values_ms, 50), "p99_ms": _pct(values_ms, 99),
            "max_ms": max(values_ms, default=float("nan"))}


class Lags(list[float]):
    """The sleeper's overshoots (ms); ``beyond_runqueue``: each less the time its thread waited
    for a CPU meanwhile (Linux's ``/proc/thread-self/schedstat``; empty elsewhere): the part of
    the lag the machine's other processes did not cause (the GIL, a collection, the loop's own
    work)."""

    beyond_runqueue: list[float]


def _runqueue_reader() -> Callable[[], float] | None:
    """The calling thread's total wait for a CPU so far (ms), or None without schedstat."""
    try:
        fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
    except OSError:
        return None

    def waited_ms() -> float:
        return int(os.pread(fd, 128, 0).split()[1]) / 1e6

    return waited_ms


@contextlib.asynccontextmanager
async def loop_lag() -> AsyncIterator[Lags]:
    """A 1 ms sleeper on the running loop; yields the list its overshoots (ms) go into.

    On exit the sleeper finishes the sleep it is in (so a hold that ends with the work measured
    is counted) and stops."""
    lags = Lags()
    lags.beyond_runqueue = []
    stopping = asyncio.Event()
    waited = _runqueue_reader()

    async def sleeper() -> None:
        while not stopping.is_set():
            w0 = waited() if waited is not None else 0.0
            t0 = time.perf_counter()
            await asyncio.sleep(PERIOD_S)
            lag = (time.perf_counter() - t0 - PERIOD_S) * 1e3
            lags.append(lag)
            if waited is not None:
                lags.beyond_runqueue.append(max(0.0, lag - (waited() - w0)))

    task = asyncio.create_task(sleeper(), name="bench-loop-lag")
    try:
        yield lags
    finally:
        stopping.set()
        await task


@contextlib.contextmanager
def gc_pauses() -> Iterator[dict[int, list[float]]]:
    """Each garbage collection's duration (ms) by generation, while inside: a collection holds
    the GIL, so the loop, whichever thread set it off."""
    import gc

    pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
    started = [0.0]

    def callback(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses[int(info["generation"])].append((time.perf_counter() - started[0]) * 1e3)

    gc.callbacks.append(callback)
    try:
        yield pauses
    finally:
        gc.callbacks.remove(callback)


def _favour_the_loop() -> None:
    """What ``cdmsense serve`` does once the daemon is built (``loop_policy.py``), unless
    ``--baseline``."""
    if FREEZE_HEAP:
        from cdmsense.loop_policy import freeze_startup_heap

        freeze_startup_heap()


def _timed(durations: list[float], fn: Callable[..., Any],
           loop_cpu: list[float] | None = None) -> Callable[..., Any]:
    """``fn`` timed (wall ms into ``durations``); with ``loop_cpu``, also the CPU time (ms) the
    loop's own thread spent in it (0 when it ran in another thread): unlike the lag, a figure
    other processes on the machine cannot inflate."""
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            durations.append((time.perf_counter() - t0) * 1e3)
            if loop_cpu is not None:
                on_loop = threading.current_thread() is threading.main_thread()
                loop_cpu.append((time.thread_time() - c0) * 1e3 if on_loop else 0.0)
    return wrapper


# --- the twin ---------------------------------------------------------------------------------

CASES: dict[str, dict[str, Any]] = {
    "no load": {},
    "obstacle 40,80,12": {"obstacle_mm": (40.0, 80.0, 12.0)},
    "tip load 0.5 N": {"tip_load_n": (0.0, 0.5)},
}


async def twin_case(overrides: dict[str, Any], scale: float, seed: int,
                    sweeps: int) -> dict[str, Any]:
    from cdmsense.clock import MonotonicClock
    from cdmsense.rig.link import LinkTiming, RigLink
    from cdmsense.rig.serial_port import SerialPortOpener
    from cdmsense.sim.params import TwinParams
    from cdmsense.sim.service import build_pty_twin

    params = TwinParams.profile("realistic", seed, **overrides)
    clock = MonotonicClock(scale=scale)
    solve_ms: list[float] = []
    step_ms: list[float] = []
    loop_cpu_ms: list[float] = []
    with tempfile.TemporaryDirectory(prefix="cdmsense-bench-lag-") as tmp:
        twin = build_pty_twin(Path(tmp) / "sim-rig.tty", params, clock)
        twin.open()
        _favour_the_loop()
        world = twin.driver.firmware.world
        kinematics = world._cdm  # the bench times the solve where it runs
        kinematics._solve_loads = _timed(solve_ms, kinematics._solve_loads)  # type: ignore[method-assign]
        firmware = twin.driver.firmware
        firmware.poll = _timed(step_ms, firmware.poll, loop_cpu_ms)  # type: ignore[method-assign]
        twin_task = asyncio.create_task(twin.run(), name="bench-twin")
        link = RigLink(SerialPortOpener(str(twin.link)), LinkTiming())
        link_task = asyncio.create_task(link.run(), name="bench-link")
        try:
            await link.wait_connected(10)
            solve_ms.clear()
            step_ms.clear()
            loop_cpu_ms.clear()
            t0 = time.perf_counter()
            async with loop_lag() as lags:
                for _ in range(sweeps):
                    await link.move("A", params.max_steps, timeout_s=60)
                    await link.move("A", 0, timeout_s=60)
            wall_s = time.perf_counter() - t0
            tip_force = world.contact_force_n
        finally:
            for task in (link_task, twin_task):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
    return {"lag": _summary(lags), "lag_beyond_runqueue": _summary(lags.beyond_runqueue),
            "solve": _summary(solve_ms), "poll": _summary(step_ms),
            "poll_loop_cpu": _summary(loop_cpu_ms), "wall_s": wall_s,
            "contact_force_n_end": tip_force}


async def run_solve(args: argparse.Namespace) -> dict[str, Any]:
    """The load solve alone, off any loop: a twin world on a manual clock, actuator A swept
    0..1440..0 in 10 ms advances; each solve's CPU time (ms) and each advance's."""
    from cdmsense.clock import ManualClock
    from cdmsense.sim.params import TwinParams
    from cdmsense.sim.world import TwinWorld

    out: dict[str, Any] = {}
    for name, overrides in CASES.items():
        if not overrides:
            continue
        params = TwinParams.profile("realistic", args.seed, **overrides)
        clock = ManualClock()
        world = TwinWorld(params, clock)
        solve_ms: list[float] = []
        advance_ms: list[float] = []
        kinematics = world._cdm  # the bench times the solve where it runs
        kinematics._solve_loads = _timed_cpu(solve_ms, kinematics._solve_loads)  # type: ignore[method-assign]
        t = 0.0
        for target in (params.max_steps, 0):
            world.move_actuator("A", target)
            while world.moving:
                t += 0.01
                c0 = time.thread_time()
                world.advance_to(t)
                advance_ms.append((time.thread_time() - c0) * 1e3)
        out[name] = {"solve_cpu": _summary(solve_ms), "advance_10ms_cpu": _summary(advance_ms)}
    return out


def _timed_cpu(durations: list[float], fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        c0 = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            durations.append((time.thread_time() - c0) * 1e3)
    return wrapper


async def run_twin(args: argparse.Namespace) -> dict[str, Any]:
    return {name: await twin_case(overrides, args.scale, args.seed, args.sweeps)
            for name, overrides in CASES.items()}


# --- the campaign -----------------------------------------------------------------------------

@contextlib.asynccontextmanager
async def daemon_app() -> AsyncIterator[Any]:
    """An httpx client on the daemon's app on a fresh data directory, and the app's services."""
    import httpx
    from pydantic import SecretStr

    from cdmsense.api.app import create_app
    from cdmsense.compose import build_services
    from cdmsense.config import Settings

    with tempfile.TemporaryDirectory(prefix="cdmsense-bench-campaign-") as tmp:
        settings = Settings(data_dir=Path(tmp), token=SecretStr(TOKEN), rig="sim",
                            camera="none", web_dir=Path(tmp) / "web")
        services = build_services(settings)
        app = create_app(settings, services)
        _favour_the_loop()
        try:
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                         base_url="http://127.0.0.1", timeout=600) as client:
                yield client, services
        finally:
            services.store.close()


def _campaign_body(repeats: int) -> dict[str, Any]:
    return {"label": "loop-lag bench", "depths": [10.0 + i for i in range(50)],
            "repeats": repeats}


async def run_campaign(args: argparse.Namespace) -> dict[str, Any]:
    results: list[dict[str, Any]] = []
    async with daemon_app() as (client, _):
        for _ in range(args.repeats):
            results.append(await _one_campaign(client, _campaign_body(20)))
    out: dict[str, Any] = {
        "trials": results[0]["trials"], "posts": len(results),
        "lag": _summary([lag for r in results for lag in r["lags"]]),
        "post_ms": _summary([r["post_ms"] for r in results]),
        "status_lag": _summary([lag for r in results for lag in r["status_lags"]]),
        "status_ms": _summary([ms for r in results for ms in r["status_ms"]]),
        "queued_at_end": results[-1]["queued"], "reads": {}, "reads_queued": 0}
    if args.reads_repeats:
        out.update(await run_reads(args))
    return out


async def run_reads(args: argparse.Namespace) -> dict[str, Any]:
    """:data:`READS`, on a fresh data directory with 50 x ``--reads-repeats`` trials queued and
    a trial of ``--long-rows`` rows stored."""
    async with daemon_app() as (client, services):
        created = await client.post("/api/campaigns", json=_campaign_body(args.reads_repeats),
                                    headers={"Authorization": f"Bearer {TOKEN}"})
        created.raise_for_status()
        trials = created.json()["trials"]
        long_id = await asyncio.to_thread(_long_trial, services.store, args.long_rows)
        ids = {"id": created.json()["id"], "queued": trials[len(trials) // 2]["id"],
               "long": long_id}
        return {"reads": await _reads(client, ids, args.read_times),
                "reads_queued": len(trials), "long_rows": args.long_rows}


# What a dashboard (and a script) reads with the campaign queued and one long trial stored:
# ``{id}`` the campaign, ``{queued}`` one of its trials half-way down the queue, ``{long}`` the
# long trial (``--long-rows`` rows).
READS = ("/api/status", "/api/campaigns/{id}", "/api/campaigns", "/api/trials/queue",
         "/api/trials", "/api/trials?limit=100", "/api/trials/{queued}",
         "/api/trials/{queued}/events", "/api/campaigns/{id}/events",
         "/api/trials/{long}", "/api/trials/{long}/rows", "/api/trials/{long}/csv")


def _long_trial(store: Any, rows: int) -> int:
    """A completed trial of ``rows`` rows, written straight into the store (a worker thread:
    it is the bench's set-up, not what it measures)."""
    from cdmsense.store.records import TrialRow

    record = store.create_trial({"label": "long"}, section=3, direction="both", label="long",
                                total_rows=rows, state="completed")
    for i in range(rows):
        store.insert_row(TrialRow(
            trial_id=record.id, index=i, phase="bend" if i < rows // 2 else "straighten",
            direction="positive", commanded_steps=10 * (i % 145), t_s=0.05 * i,
            e_l_mm=20.0 + 0.001 * i, e_r_mm=21.0, r_l=500.5 + i % 7, r_r=600.25, n_samples=10,
            e_l_sd_mm=0.01, e_r_sd_mm=0.02, r_l_sd=0.5, r_r_sd=0.4,
            joints_mm=tuple((10.0 * k + 0.01 * i, -1.0 * k) for k in range(1, 6)),
            joint_sd_mm=(0.1, 0.2, 0.3, 0.4, 0.5), n_frames=5, wall_time_s=1.7e9 + i))
    return int(record.id)


async def _reads(client: Any, ids: dict[str, int], times: int) -> dict[str, dict[str, float]]:
    """Each GET of :data:`READS` ``times`` times: the loop's lag while served (max, ms, over
    the times) and its wall time (median, ms)."""
    out: dict[str, dict[str, float]] = {}
    for url in READS:
        lag_max: list[float] = []
        wall_ms: list[float] = []
        collections_ms: list[float] = []
        for _ in range(times):
            with gc_pauses() as pauses:
                async with loop_lag() as lags:
                    await asyncio.sleep(0.02)
                    t0 = time.perf_counter()
                    (await client.get(url.format(**ids), timeout=600)).raise_for_status()
                    wall_ms.append((time.perf_counter() - t0) * 1e3)
            lag_max.append(max(lags, default=float("nan")))
            collections_ms.extend(ms for gen in pauses.values() for ms in gen)
        out[url] = {"lag_max_ms": max(lag_max), "get_ms": _pct(wall_ms, 50),
                    "gc_max_ms": max(collections_ms, default=0.0)}
    return out


async def _one_campaign(client: Any, body: dict[str, Any]) -> dict[str, Any]:
    """One POST (lag while it is served), then five ``GET /api/status`` with the queue it left
    (a dashboard polls that; lag while they are served)."""
    async with loop_lag() as lags:
        await asyncio.sleep(0.02)
        t0 = time.perf_counter()
        answer = await client.post("/api/campaigns", json=body,
                                   headers={"Authorization": f"Bearer {TOKEN}"})
        post_ms = (time.perf_counter() - t0) * 1e3
    answer.raise_for_status()
    status_ms: list[float] = []
    async with loop_lag() as status_lags:
        for _ in range(5):
            await asyncio.sleep(0.01)
            t0 = time.perf_counter()
            status = await client.get("/api/status")
            status_ms.append((time.perf_counter() - t0) * 1e3)
    status.raise_for_status()
    return {"id": answer.json()["id"], "trials": len(answer.json()["trials"]),
            "post_ms": post_ms, "lags": list(lags),
            "status_ms": status_ms, "status_lags": list(status_lags),
            "queued": status.json()["queue"]["waiting"]}


# --- output -----------------------------------------------------------------------------------

def _verdict(lag: dict[str, float]) -> str:
    ok = lag["p99_ms"] <= LAG_P99_TARGET_MS and lag["max_ms"] <= LAG_MAX_TARGET_MS
    return "PASS" if ok else "FAIL"


def _fmt(s: dict[str, float]) -> str:
    return f"{s['p50_ms']:.2f} / {s['p99_ms']:.2f} / {s['max_ms']:.2f}"


def print_table(result: dict[str, Any]) -> None:
    print(f"loop lag of a {PERIOD_S * 1e3:g} ms sleeper, p50 / p99 / max ms "
          f"(target p99 <= {LAG_P99_TARGET_MS:g}, max <= {LAG_MAX_TARGET_MS:g})")
    idle = result["idle"]
    print(f"idle ({idle['seconds']:g} s, the machine's noise)  lag {_fmt(idle['lag'])}   "
          f"beyond the run queue {_fmt(idle['lag_beyond_runqueue'])}")
    for name, case in result.get("solve", {}).items():
        print(f"solve alone, {name:<18}  CPU per solve {_fmt(case['solve_cpu'])} "
              f"(n {case['solve_cpu']['n']})   per 10 ms advance {_fmt(case['advance_10ms_cpu'])}")
    for name, case in result.get("twin", {}).items():
        print(f"twin, {name:<18}  lag {_fmt(case['lag'])}  {_verdict(case['lag'])}   "
              f"beyond the run queue {_fmt(case['lag_beyond_runqueue'])}   "
              f"solve {_fmt(case['solve'])} (n {case['solve']['n']})   "
              f"poll {_fmt(case['poll'])}   loop CPU in poll {_fmt(case['poll_loop_cpu'])}   "
              f"sweeps {case['wall_s']:.1f} s")
    if "campaign" in result:
        c = result["campaign"]
        print(f"campaign POST, {c['trials']} trials, x{c['posts']}  lag {_fmt(c['lag'])}  "
              f"{_verdict(c['lag'])}   POST {_fmt(c['post_ms'])}")
        print(f"GET /api/status, up to {c['queued_at_end']} queued  lag "
              f"{_fmt(c['status_lag'])}  {_verdict(c['status_lag'])}   GET "
              f"{_fmt(c['status_ms'])}")
    gc = result["gc"]
    print(f"garbage collections ({'heap frozen' if gc['frozen'] else 'heap not frozen'}; GIL "
          f"switch interval {gc['switch_interval_ms']:g} ms), "
          "each holding the GIL: " + ", ".join(
              f"gen {g} n {gc[f'gen{g}']['n']} p50 / max {gc[f'gen{g}']['p50_ms']:.2f} / "
              f"{gc[f'gen{g}']['max_ms']:.2f} ms" for g in (0, 1, 2)))
    for c in (result.get("campaign", {}), result.get("reads", {})):
        for url, read in c.get("reads", {}).items():
            ok = "PASS" if read["lag_max_ms"] <= LAG_MAX_TARGET_MS else "FAIL"
            print(f"GET {url:<28} {c['reads_queued']} queued, {c['long_rows']} rows  "
                  f"lag max {read['lag_max_ms']:.2f}  {ok}   GET {read['get_ms']:.2f}   "
                  f"longest collection {read['gc_max_ms']:.2f}")


async def run_idle(args: argparse.Namespace) -> dict[str, Any]:
    """The sleeper alone for ``--idle-s``: the machine's own noise (other processes, the
    scheduler), the floor under every figure above."""
    async with loop_lag() as lags:
        await asyncio.sleep(args.idle_s)
    return {"lag": _summary(lags), "lag_beyond_runqueue": _summary(lags.beyond_runqueue),
            "seconds": args.idle_s}


async def run(args: argparse.Namespace) -> dict[str, Any]:
    parts: dict[str, Callable[[argparse.Namespace], Awaitable[dict[str, Any]]]] = {
        "idle": run_idle, "solve": run_solve, "twin": run_twin, "campaign": run_campaign,
        "reads": run_reads}
    # "all": the campaign part includes the reads.
    chosen = [p for p in parts if p != "reads"] if args.part == "all" else ["idle", args.part]
    out: dict[str, Any] = {}
    with gc_pauses() as pauses:
        for name in chosen:
            out[name] = await parts[name](args)
    out["gc"] = {"frozen": FREEZE_HEAP,
                 "switch_interval_ms": sys.getswitchinterval() * 1e3,
                 **{f"gen{g}": _summary(v) for g, v in pauses.items()}}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=["all", "solve", "twin", "campaign", "reads"],
                        default="all", help="what to measure after the idle loop (default "
                        "all: solve, twin, campaign with its reads)")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="twin clock speed-up (default 1, the daemon's default)")
    parser.add_argument("--sweeps", type=int, default=1,
                        help="A 0..1440..0 sweeps per twin case (default 1: 7.2 s at x1)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="1000-trial campaigns posted (default 3)")
    parser.add_argument("--reads-repeats", type=int, default=20, choices=range(0, 21),
                        metavar="R", help="the dashboard's reads with a campaign of 50 depths "
                        "x R repeats queued (default 20: 1000 trials; 0: skip them)")
    parser.add_argument("--long-rows", type=int, default=10_000, metavar="N",
                        help="rows of the long trial the reads include (default 10000: one "
                        "page of GET /api/trials/{id}/rows)")
    parser.add_argument("--read-times", type=int, default=3, metavar="K",
                        help="each read asked K times (default 3): lag max over them, GET "
                        "median")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--idle-s", type=float, default=3.0,
                        help="seconds of the sleeper alone first (default 3)")
    parser.add_argument("--baseline", action="store_true",
                        help="leave the daemon's heap unfrozen (cdmsense serve freezes it, "
                        "loop_policy.py; code without it does not)")
    parser.add_argument("--switch-interval-ms", type=float, metavar="MS",
                        help="set the GIL's switch interval (Python's default: 5 ms; the "
                        "daemon leaves it)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    global FREEZE_HEAP
    FREEZE_HEAP = not args.baseline
    if args.switch_interval_ms is not None:
        sys.setswitchinterval(args.switch_interval_ms / 1e3)
    result = asyncio.run(run(args))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
