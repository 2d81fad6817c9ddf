"""Inference latency per estimate, one at a time on one thread, as the daemon calls a model.

For every model in the models folder (the shipped ones: paper, fast, full, history, depth) and,
as the baseline in the same run, the paper architecture in fp32: p50/p99 of one
``OnnxModel.predict_one`` call (ONNX Runtime, ``intra_op_num_threads=1``), of one whole
``Estimator.predict`` (with the latency bookkeeping) for the active model and for the depth
model at depths between the sections, and of PyTorch eager at batch 1 when torch is installed.
A history model (``estimator.state``) is timed with its state fed in and out on every call, on
its own and as the daemon's stream calls it (``Estimator.note_seq`` + ``predict``), beside the
stateless fast model in the same run; both daemon paths also in thread CPU time (the wall-clock
p99 on a shared machine measures its load). Ratios are to the paper fp32 model in this run and to
the paper's 1.16 ms.

Paced (``--paced-calls``, 0 to skip): the daemon does not call a model back to back but once per
sample, 50 ms apart at 20 Hz (``--gap-ms``). The same calls are timed that way too, beside a
reference with no ONNX in it (three 128×128 float32 matrix products in numpy, back to back and
paced, in the same run, and paced with the gap spent busy instead of asleep): when the reference
slows down as much as the models after a gap, what the daemon pays is the machine's (its caches
and cores after other work or idling), not ONNX Runtime's or the daemon's code.

    .venv/bin/python bench/inference.py [--models models] [--calls 20000] [--paced-calls 200]
        [--gap-ms 50] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator import Estimator, OnnxModel
from cdmsense.estimator.state import HistoryOnnxModel, load_model
from cdmsense.estimator.timing import (
    cpu_time_calls,
    stream_call,
    time_calls,
    time_paced_calls,
)

PAPER_LATENCY_US = 1160.0
REPO = Path(__file__).resolve().parents[1]


def _inputs(n: int = 512, seed: int = 0) -> np.ndarray:
    """Plausible sensor readings across the five sections and ±90°."""
    rng = np.random.default_rng(seed)
    depth = rng.choice([17.68, 37.32, 56.96, 76.60, 96.24], n)
    bend = rng.uniform(-11, 11, n)
    rl = 512 + np.clip(bend, 0, None) * 30 + rng.normal(0, 1, n)
    rr = 512 + np.clip(-bend, 0, None) * 30 + rng.normal(0, 1, n)
    return np.stack([rl, rr, depth - bend, depth + bend], axis=1)


def _torch_eager(model: OnnxModel, x: np.ndarray, calls: int) -> dict[str, float] | None:
    """The same architecture in PyTorch eager at batch 1, one thread (None without torch).

    Its weights are freshly initialised: the time of a dense layer does not depend on them.
    """
    try:
        import torch

        from cdmsense.training.network import CalibrationNet
    except ImportError:
        return None
    torch.set_num_threads(1)
    width = int(model.sidecar.raw["architecture"]["width"])
    net = CalibrationNet(model.output_width, width).eval()
    buf = torch.zeros(1, 4)

    def call(a: float, b: float, c: float, d: float) -> object:
        buf[0, 0], buf[0, 1], buf[0, 2], buf[0, 3] = a, b, c, d
        with torch.inference_mode():
            return net(buf)

    return time_calls(call, x, calls)


def run(models_dir: Path, calls: int) -> list[dict[str, Any]]:
    x = _inputs()
    rows: list[dict[str, Any]] = []
    paths = sorted(models_dir.glob("*.onnx"))
    paper = next((p for p in paths if p.stem == "paper"), None)
    order = ([paper] if paper else []) + [p for p in paths if p != paper]
    for path in order:
        model = load_model(path, threads=1)
        arch = model.sidecar.raw.get("architecture", {})
        t = time_calls(model.predict_one, x, calls)
        stateful = isinstance(model, HistoryOnnxModel)
        rows.append({"what": f"{model.name} (ONNX Runtime{', state in/out' if stateful else ''})",
                     "width": arch.get("width"),
                     "precision": str(arch.get("precision", "?")).split(" ")[0],
                     "outputs": model.output_width, **t})
        if stateful:
            rows.append(_history_in_estimator(path, x, calls))
            continue
        assert isinstance(model, OnnxModel)
        if path == paper or model.name == "fast":
            eager = _torch_eager(model, x, max(2000, calls // 4))
            if eager is not None:
                rows.append({"what": f"{model.name} (torch eager)", "width": arch.get("width"),
                             "precision": "fp32", "outputs": model.output_width, **eager})
    est = Estimator([models_dir])
    if est.active_name is not None:
        sec = np.array([1, 2, 3, 4, 5])[np.argmin(np.abs(
            x[:, 2:].mean(axis=1)[:, None] - np.array([17.68, 37.32, 56.96, 76.60, 96.24])),
            axis=1)]
        rows_in = [(*map(float, r), int(s)) for r, s in zip(x, sec, strict=True)]
        i = 0

        def predict(a: float, b: float, c: float, d: float) -> object:
            nonlocal i
            i += 1
            return est.predict(a, b, c, d, rows_in[i % len(rows_in)][4])

        t = time_calls(predict, x, calls)
        rows.append({"what": f"Estimator.predict ({est.active_name})", "width": None,
                     "precision": "", "outputs": None, **t})
        # As the daemon builds it: the thread's CPU clock read around each estimate (for the
        # status's cpu_p99_us), outside the estimate's own timed window but inside this one.
        est_cpu = Estimator([models_dir], active=est.active_name, cpu_clock=True)

        def predict_cpu(a: float, b: float, c: float, d: float) -> object:
            nonlocal i
            i += 1
            return est_cpu.predict(a, b, c, d, rows_in[i % len(rows_in)][4])

        t = time_calls(predict_cpu, x, calls)
        rows.append({"what": f"Estimator.predict ({est.active_name}, +CPU clock)",
                     "width": None, "precision": "", "outputs": None, **t})
    rows.extend(daemon_paths_cpu(models_dir, x, calls))
    if (models_dir / "depth.onnx").is_file():
        # The depth model as the stream calls it: every sample, at any depth (here between the
        # sections), the depth input from the encoders' mean.
        # With its partner (the full model) beside it, each estimate also asks the partner for
        # the radii (estimator.intervals.PartnerRadii); alone, it streams its fixed radii: the
        # same inputs, one after the other, in the same run.
        x_any = _inputs_any_depth()
        with tempfile.TemporaryDirectory() as alone:
            for suffix in (".onnx", ".json"):
                shutil.copy(models_dir / f"depth{suffix}", Path(alone) / f"depth{suffix}")
            for label, folder in (("+ partner: radii", models_dir),
                                  ("alone: fixed radii", Path(alone))):
                depth_est = Estimator([folder], active="depth")
                t = time_calls(lambda a, b, c, d, e=depth_est: e.predict(a, b, c, d, 3),
                               x_any, calls)
                rows.append({"what": f"Estimator (depth {label})", "width": None,
                             "precision": "", "outputs": None, **t})
    return rows


def paced(models_dir: Path, calls: int, gap_ms: float) -> list[dict[str, Any]]:
    """The daemon's pace: each call ``gap_ms`` after the last, for the estimator paths the
    stream uses (the depth model with its partner, and the active model), each also back to
    back in the same run, beside the numpy reference (no ONNX) timed both ways."""
    x_any = _inputs_any_depth()
    rng = np.random.default_rng(2)
    w = rng.standard_normal((128, 128)).astype(np.float32) / 11.3
    v = rng.standard_normal((1, 128)).astype(np.float32)

    def reference(a: float, b: float, c: float, d: float) -> object:
        return np.tanh(v @ w @ w @ w)

    paths: list[tuple[str, Any]] = [("numpy: three 128x128 matmuls (no ONNX)", reference)]
    if (models_dir / "depth.onnx").is_file():
        depth_est = Estimator([models_dir], active="depth")
        kind = str(depth_est.status().get("intervals") or "")
        label = "depth + partner" if kind.startswith("per reading") else "depth"
        paths.append((f"Estimator ({label})",
                      lambda a, b, c, d: depth_est.predict(a, b, c, d, 3)))
    fast = models_dir / "fast.onnx"
    if fast.is_file():
        fast_est = Estimator([models_dir], active=fast)
        paths.append(("Estimator (fast)", lambda a, b, c, d: fast_est.predict(a, b, c, d, 3)))
    rows = []
    for label, call in paths:
        tight = time_calls(call, x_any, max(calls * 10, 2000))
        slow = time_paced_calls(call, x_any, calls, gap_ms / 1000.0)
        timed = [("back to back", tight), (f"{gap_ms:g} ms apart", slow)]
        if call is reference:  # the same gap spent busy: the CPU never idles
            timed.append((f"{gap_ms:g} ms apart, busy between",
                          time_paced_calls(call, x_any, calls, gap_ms / 1000.0, spin=True)))
        for pace, t in timed:
            rows.append({"what": f"{label}, {pace}", "width": None, "precision": "",
                         "outputs": None, "base_p50_us": tight["p50_us"], **t})
    return rows


def _history_in_estimator(path: Path, x: np.ndarray, calls: int) -> dict[str, Any]:
    """A history model as the stream calls it: the sample's seq noted, then predict."""
    t = time_calls(stream_call(Estimator([path.parent], active=path)), x, calls)
    return {"what": f"Estimator ({path.stem}: note_seq+predict)", "width": None,
            "precision": "", "outputs": None, **t}


def daemon_paths_cpu(models_dir: Path, x: np.ndarray, calls: int) -> list[dict[str, Any]]:
    """The history model as the stream calls it and the stateless fast model through the
    same Estimator path, in thread CPU time, in the same run (one after the other, twice, so
    a burst of load on the machine does not favour one)."""
    paths = [p for p in (models_dir / "history.onnx", models_dir / "fast.onnx") if p.is_file()]
    # One call per estimator, kept across the passes: each one's seq runs on unbroken.
    stream = {p.stem: stream_call(Estimator([models_dir], active=p)) for p in paths}
    results: dict[str, list[dict[str, float]]] = {name: [] for name in stream}
    for _ in range(2):
        for name, call in stream.items():
            results[name].append(cpu_time_calls(call, x, calls // 2))
    rows = []
    for name, parts in results.items():
        merged = {k: float(np.mean([p[k] for p in parts])) for k in parts[0]}
        merged["calls"] = float(sum(p["calls"] for p in parts))
        rows.append({"what": f"CPU time: Estimator ({name})", "width": None,
                     "precision": "", "outputs": None, **merged})
    return rows


def _inputs_any_depth(n: int = 512, seed: int = 1) -> np.ndarray:
    """Readings with the sensors anywhere along the body (17.7..96.2 mm), not at a section."""
    x = _inputs(n, seed)
    depth = np.random.default_rng(seed).uniform(17.68, 96.24, n)
    bend = (x[:, 3] - x[:, 2]) / 2.0
    x[:, 2], x[:, 3] = depth - bend, depth + bend
    return x


def table(rows: list[dict[str, Any]]) -> str:
    base = next((r for r in rows if r["what"] == "paper (ONNX Runtime)"), rows[0])
    fast = next((r for r in rows if r["what"] == "fast (ONNX Runtime)"), base)
    head = (f"{'what':40} {'width':>5} {'prec':>5} {'p50 µs':>8} {'p99 µs':>8} "
            f"{'vs paper fp32 (p50)':>20} {'vs paper 1.16 ms':>17} {'p99 / fast p99':>15}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['what']:40} {r['width'] or '':>5} {r['precision']:>5} {r['p50_us']:8.1f} "
            f"{r['p99_us']:8.1f} {base['p50_us'] / r['p50_us']:19.1f}× "
            f"{PAPER_LATENCY_US / r['p50_us']:16.1f}× {r['p99_us'] / fast['p99_us']:14.2f}×")
    return "\n".join(lines)


def paced_table(rows: list[dict[str, Any]]) -> str:
    """Each path's paced row beside its back-to-back row: the slowdown a gap costs."""
    head = f"{'what':58} {'p50 µs':>8} {'p99 µs':>8} {'p50 vs back to back':>20}"
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = r["p50_us"] / r["base_p50_us"]
        lines.append(f"{r['what']:58} {r['p50_us']:8.1f} {r['p99_us']:8.1f} {ratio:19.1f}×")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=REPO / "models",
                        help="folder of ONNX models with sidecars [models/]")
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per model")
    parser.add_argument("--paced-calls", type=int, default=200,
                        help="calls timed at the daemon's pace per path, 0 to skip [200]")
    parser.add_argument("--gap-ms", type=float, default=50.0,
                        help="time between paced calls, ms (50: one sample at 20 Hz) [50]")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if not any(args.models.glob("*.onnx")):
        print(f"no models in {args.models}: run `make model` first", file=sys.stderr)
        return 1
    rows = run(args.models, args.calls)
    paced_rows = paced(args.models, args.paced_calls, args.gap_ms) if args.paced_calls else []
    if args.json:
        print(json.dumps({"rows": rows, "paced": paced_rows, "gap_ms": args.gap_ms,
                          "paper_latency_us": PAPER_LATENCY_US,
                          "cpu_count": os.cpu_count()}, indent=2))
    else:
        print(f"one estimate per call, one thread, {args.calls} calls per model "
              f"(os.cpu_count()={os.cpu_count()}, load avg {os.getloadavg()[0]:.2f})")
        print(table(rows))
        if paced_rows:
            print(f"\nat the daemon's pace: {args.paced_calls} calls {args.gap_ms:g} ms apart, "
                  "each beside the same calls back to back")
            print(paced_table(paced_rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
