"""Scan fusion's cost per reading, one at a time on one thread, as the daemon's scan mode calls it.

p50/p99 of one ``ScanFusion.observe`` (prediction plus both sensors' Kalman updates over the
52-state notch-wise bend), of ``joints_mm`` (integrating the profile into the five joints) and
of ``joint_sd_mm`` (the joints' SD from the covariance) and of ``r90_mm`` (the streamed radius:
that SD, the profile's uneven bend, the phase's scale); as the baseline in the same run, one
``predict_one`` of the shipped full-shape network (ONNX Runtime, one thread). The scan mode
makes one reading per stop of a sweep (a few a second), so this is far from its budget; it is
measured to keep it so.

    .venv/bin/python bench/scan_fusion.py [--model models/scan-fusion.json] [--calls 5000] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator import OnnxModel
from cdmsense.estimator.timing import time_calls
from cdmsense.shape.fusion import ReadingModel, ScanFusion

REPO = Path(__file__).resolve().parents[1]


def _timed(call: Callable[[int], object], repeats: int, warmup: int = 100) -> dict[str, float]:
    for i in range(warmup):
        call(i)
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter_ns()
        call(i)
        out[i] = (time.perf_counter_ns() - t0) / 1000.0
    return {"p50_us": float(np.percentile(out, 50)), "p99_us": float(np.percentile(out, 99)),
            "mean_us": float(out.mean()), "calls": repeats}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=REPO / "models" / "scan-fusion.json")
    parser.add_argument("--network", type=Path, default=REPO / "models" / "full.onnx")
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    fusion = ScanFusion(ReadingModel.load(args.model), max_steps=1440)
    depths = np.linspace(1.0, 86.0, 12)
    rng = np.random.default_rng(0)
    adc = 512 + rng.normal(0, 1, (len(depths), 2)) + depths[:, None] * np.array([0.8, 0.1])

    def observe(i: int) -> None:
        k = i % len(depths)
        fusion.observe(t_s=i * 0.5, rl=float(adc[k, 0]), rr=float(adc[k, 1]),
                       el_mm=float(depths[k]), er_mm=float(depths[k]), ma=900, mb=0)

    results: dict[str, Any] = {
        "observe": _timed(observe, args.calls),
        "joints_mm": _timed(lambda _: fusion.joints_mm(), args.calls),
        "joint_sd_mm": _timed(lambda _: fusion.filter.joint_sd_mm(), max(100, args.calls // 20)),
        # The streamed radius: joint_sd_mm plus the uneven bend and the phase's scale.
        "r90_mm": _timed(lambda _: fusion.r90_mm(), max(100, args.calls // 20)),
    }
    if args.network.is_file():
        net = OnnxModel(args.network, threads=1)
        x = np.stack([adc[:, 0], adc[:, 1], depths, depths], axis=1)
        results["baseline_full_predict_one"] = time_calls(net.predict_one, x, args.calls)
        base = results["baseline_full_predict_one"]["p50_us"]
        for name in ("observe", "joints_mm", "joint_sd_mm", "r90_mm"):
            results[name]["ratio_p50_to_baseline"] = results[name]["p50_us"] / base
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for name, r in results.items():
            ratio = r.get("ratio_p50_to_baseline")
            print(f"{name:28s} p50 {r['p50_us']:8.1f} µs  p99 {r['p99_us']:8.1f} µs"
                  + ("" if ratio is None else f"  x{ratio:5.1f} of the full network's call"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
