"""The history model's latency at the daemon's pace, written into its report.

``history_eval`` times the estimate back to back: each call finds the model's weights and code
in the core's caches. The daemon calls it once per sample, 50 ms apart at 20 Hz, and sleeps in
between. This times the same path (``Estimator.note_seq`` + ``predict``, as the shape stream
calls it) that way, in wall-clock and in the thread's CPU time, beside the same calls back to
back and beside a reference with no ONNX in it (three 128x128 float32 matrix products in numpy)
timed both ways in the same run: when the reference slows down as much after a gap, what the
daemon pays is the machine's, not the model's. The result goes into the report as
``timing_paced``; ``history_eval.targets_markdown`` judges the p99 target on both paces.

Run: ``python -m cdmsense.training.history_pace --report docs/data/history.json``.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator.state import HistoryOnnxModel
from cdmsense.estimator.timing import stream_call, time_calls, time_paced_calls
from cdmsense.training.dataset import load_dataset

Call = Callable[[float, float, float, float], object]


def _history_call(model: Path) -> Call:
    from cdmsense.estimator import Estimator

    # cpu_clock: as the daemon builds its estimator (compose.build_services).
    return stream_call(Estimator([model.parent], active=model, cpu_clock=True))


def _reference() -> Call:
    rng = np.random.default_rng(2)
    w = rng.standard_normal((128, 128)).astype(np.float32) / 11.3
    v = rng.standard_normal((1, 128)).astype(np.float32)

    def call(a: float, b: float, c: float, d: float) -> object:
        return np.tanh(v @ w @ w @ w)

    return call


def paced_timing(model: Path, x: np.ndarray, calls: int, gap_s: float) -> dict[str, Any]:
    """p50/p99 (µs) of the history path and the reference, back to back and ``gap_s`` apart."""
    rows: dict[str, Any] = {}
    for label, call in (("history (Estimator.note_seq + predict)", _history_call(model)),
                        ("numpy reference: three 128x128 matmuls, no ONNX", _reference())):
        rows[f"{label}, back to back"] = time_calls(call, x, max(10 * calls, 2000))
        rows[f"{label}, {1000 * gap_s:g} ms apart"] = time_paced_calls(call, x, calls, gap_s)
    return {"rows": rows, "calls": calls, "gap_ms": 1000 * gap_s, "cpu_count": os.cpu_count(),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def slowdowns(paced: dict[str, Any]) -> dict[str, float]:
    """Each path's p99 after the gap as a multiple of its p99 back to back."""
    rows = paced["rows"]
    gap = f"{paced['gap_ms']:g} ms apart"
    out = {}
    for key, row in rows.items():
        if key.endswith(gap):
            label = key[: -len(gap) - 2]
            out[label] = row["p99_us"] / rows[f"{label}, back to back"]["p99_us"]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", type=Path, default=Path("docs/data/history.json"),
                        help="the history report to add timing_paced to (written back)")
    parser.add_argument("--model", type=Path, default=Path("models/history.onnx"))
    parser.add_argument("--fresh", type=Path, required=True,
                        help="the report's fresh campaign (archive or CSV folder): the inputs")
    parser.add_argument("--calls", type=int, default=200, help="paced calls per path [200]")
    parser.add_argument("--gap-ms", type=float, default=50.0,
                        help="time between paced calls, ms (50: one sample at 20 Hz) [50]")
    args = parser.parse_args(argv)
    report = json.loads(args.report.read_text())
    if HistoryOnnxModel(args.model).sidecar.raw["onnx_sha256"] != report["model"]["sha256"]:
        parser.error(f"{args.model} is not the model {args.report} scored (sha256 differs)")
    fresh = load_dataset(args.fresh)
    if fresh.content_sha256 != report["fresh"]["content_sha256"]:
        parser.error(f"{args.fresh} is not the fresh campaign {args.report} scored "
                     "(its content's sha256 differs)")
    x = np.concatenate([t.inputs for t in fresh.trials])
    report["timing_paced"] = paced_timing(args.model, x, args.calls, args.gap_ms / 1000.0)
    args.report.write_text(json.dumps(report, indent=2) + "\n")
    for what, r in report["timing_paced"]["rows"].items():
        print(f"{what}: p50 {r['p50_us']:.1f} µs, p99 {r['p99_us']:.1f} µs")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
