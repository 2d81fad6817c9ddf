"""Build the shipped models and the accuracy/latency trade-off (what ``make model`` runs).

``python -m cdmsense.training.build --data ARCHIVE --out models [--sweep-dir DIR]`` trains, on
one dataset and one seeded split:

* ``paper``: the paper's network (width 1024, fp32);
* ``fast``: the same architecture at width 128 (fp32), the model the daemon runs by default;
* ``full``: all five joints out, width 256;

and, for the trade-off table only (written to the sweep folder, not shipped), widths 64, 256
and 512 and the int8 versions of ``paper`` and ``fast``. Every model is then timed one estimate
at a time on one thread in this same process, and ``tradeoff.md``/``.json``/``.png`` go beside
the shipped models.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from cdmsense.estimator.model import OnnxModel
from cdmsense.estimator.timing import time_model
from cdmsense.training.dataset import Dataset, inputs_of, load_dataset
from cdmsense.training.train import VARIANT_DEFAULTS, TrainConfig, train_model, write_int8

PAPER = TrainConfig(variant="paper", **VARIANT_DEFAULTS["paper"], threads=1, name="paper",
                    int8=True)
FAST = TrainConfig(variant="fast", **VARIANT_DEFAULTS["fast"], threads=1, name="fast", int8=True)
FULL = TrainConfig(variant="full", **VARIANT_DEFAULTS["full"], threads=1, name="full")
SWEEP_WIDTHS = (64, 256, 512)


def _row(path: Path, data: Dataset, test_names: list[str], repeats: int) -> dict[str, Any]:
    model = OnnxModel(path)
    sc = model.sidecar.raw
    test = sc["metrics"]["test"]
    x = inputs_of(data.subset(test_names))
    timing = time_model(model, x, repeats)
    arch = sc["architecture"]
    return {"name": model.name, "variant": sc["variant"], "width": arch["width"],
            "precision": arch["precision"].split(" ")[0],
            "onnx_mb": round(sc["onnx_bytes"] / 1e6, 3),
            "total_mean_mm": test["total_mean_mm"], "mean_mm": test["mean_mm"],
            "r2": test["r2"], **timing}


def tradeoff_markdown(rows: list[dict[str, Any]], baseline: str) -> str:
    base = next(r for r in rows if r["name"] == baseline)
    lines = ["| model | outputs | width | precision | ONNX (MB) | total mean error (mm) | "
             "joint 5 (mm) | R² | p50 (µs) | p99 (µs) | p50 speed-up vs paper fp32 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        outs = "5 joints" if r["variant"] == "full" else "1 joint"
        lines.append(
            f"| {r['name']} | {outs} | {r['width']} | {r['precision']} | {r['onnx_mb']:.2f} | "
            f"{r['total_mean_mm']:.3f} | {r['mean_mm'][4]:.3f} | {r['r2']:.5f} | "
            f"{r['p50_us']:.1f} | {r['p99_us']:.1f} | {base['p50_us'] / r['p50_us']:.1f}× |")
    return "\n".join(lines)


def build(data_path: Path, out: Path, sweep_dir: Path, *, seed: int = 0, sweep: bool = True,
          repeats: int = 5000, progress: bool = True) -> dict[str, Any]:
    t0 = time.perf_counter()
    data = load_dataset(data_path)
    out.mkdir(parents=True, exist_ok=True)
    if sweep_dir.exists():
        shutil.rmtree(sweep_dir)
    sweep_dir.mkdir(parents=True)
    paths: list[Path] = []
    shipped: list[Path] = []
    for cfg in (PAPER, FAST, FULL):
        cfg = replace(cfg, seed=seed)
        # Shipped models go to ``out``; their int8 twins only to the sweep folder.
        result = train_model(data, out, replace(cfg, int8=False), progress=progress)
        shipped.append(result.onnx_path)
        paths.append(result.onnx_path)
        if cfg.int8:
            sidecar = json.loads(result.onnx_path.with_suffix(".json").read_text())
            paths += write_int8(result.onnx_path.read_bytes(), sidecar, sweep_dir,
                                f"{cfg.model_name}-int8", data, result.split, report=False)
    test_names = list(json.loads(shipped[0].with_suffix(".json").read_text())["split"]["test"])
    if sweep:
        for width in SWEEP_WIDTHS:
            cfg = replace(FAST, seed=seed, width=width, name=f"w{width}", int8=False,
                          epochs=PAPER.epochs if width >= 512 else FAST.epochs,
                          batch_size=PAPER.batch_size if width >= 512 else FAST.batch_size,
                          lr=1e-3 if width >= 256 else FAST.lr)
            r = train_model(data, sweep_dir, cfg, progress=progress, report=False)
            paths.append(r.onnx_path)
    rows = [_row(p, data, test_names, repeats) for p in paths]
    rows.sort(key=lambda r: (r["variant"] == "full", -r["p50_us"]))
    table = tradeoff_markdown(rows, "paper")
    from cdmsense.training.plots import plot_tradeoff

    plot_tradeoff([r for r in rows if r["variant"] != "full"], out / "tradeoff.png")
    summary = {"dataset": data.describe(), "seed": seed, "rows": rows,
               "timing": "one estimate per call, ONNX Runtime, intra_op_num_threads=1, "
                         f"{repeats} calls on the test trials' inputs, same process",
               "seconds": round(time.perf_counter() - t0, 1)}
    (out / "tradeoff.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "tradeoff.md").write_text(
        "# Accuracy / latency of the variants\n\n"
        f"Dataset `{data.path}` ({data.source}); test trials of the seed-{seed} split; "
        f"{summary['timing']}.\n\n" + table + "\n\n![trade-off](tradeoff.png)\n")
    print(table)
    print(f"built in {summary['seconds']} s")
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="campaign archive or folder")
    parser.add_argument("--out", type=Path, default=Path("models"))
    parser.add_argument("--sweep-dir", type=Path, default=Path("build/model-sweep"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-sweep", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    try:
        import torch  # noqa: F401
    except ImportError:
        from cdmsense.training.train import TRAIN_EXTRA_HINT

        print(TRAIN_EXTRA_HINT, file=sys.stderr)
        return 2
    build(args.data, args.out, args.sweep_dir, seed=args.seed, sweep=not args.no_sweep,
          progress=not args.quiet)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
