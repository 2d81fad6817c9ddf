"""Build the shipped depth model (what ``make model`` runs after the other models).

``python -m cdmsense.training.build_depth --data UNIFORM_CAMPAIGN [--also SECTIONS_CAMPAIGN]
--out models`` trains ``depth`` (all five joints from ``(R_L, R_R, E_L, E_R, depth_mm)``,
width 256) on one seeded split by trial of a campaign at uniform depths, with the trials of a
campaign at the sections added (``--also``: the larger campaign the fast and full models train
on, so the sections are covered as densely as the full model has them); writes
``models/depth.onnx``, its sidecar and its report. The training is the full-shape recipe on a
shorter schedule: on these campaigns its validation loss is lowest within the first epochs (the
full model's best epoch is 6), so 24 epochs keep the build near a minute.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import time
from pathlib import Path

from cdmsense.training.calibration_campaign import DEPTH_CONFIDENCE, calibrate_on_campaign
from cdmsense.training.dataset import Dataset, load_dataset
from cdmsense.training.intervals import calibrate_model
from cdmsense.training.train import VARIANT_DEFAULTS, TrainConfig, train_model

DEPTH = TrainConfig(variant="depth", **{**VARIANT_DEFAULTS["depth"], "epochs": 24,
                                        "patience": 10}, threads=1, name="depth")


def merged(primary: Dataset, extra: Dataset | None) -> Dataset:
    """``primary``'s trials then ``extra``'s (their names prefixed ``also_``); ``primary``
    names the dataset (its path and manifest), the content hash covers both."""
    if extra is None:
        return primary
    trials = (*primary.trials,
              *(dataclasses.replace(t, name=f"also_{t.name}") for t in extra.trials))
    digest = hashlib.sha256(f"{primary.content_sha256}+{extra.content_sha256}".encode())
    manifest = dict(primary.manifest or {})
    manifest["also"] = {"path": str(extra.path.resolve()), "trials": len(extra.trials),
                        "content_sha256": extra.content_sha256,
                        "manifest_sha256": extra.manifest_sha256}
    return dataclasses.replace(primary, trials=trials, content_sha256=digest.hexdigest(),
                               manifest=manifest)


def build_depth(data_path: Path, out: Path, *, also: Path | None = None, seed: int = 0,
                progress: bool = True, without_depth: bool = False,
                calibrate_on: Path | None = None) -> Path:
    """Train and write ``depth`` (``without_depth``: the ablation, the same recipe and data
    with the four readings alone, ``depth.no-depth``)."""
    t0 = time.perf_counter()
    data = merged(load_dataset(data_path), load_dataset(also) if also is not None else None)
    config = dataclasses.replace(DEPTH, seed=seed)
    if without_depth:
        config = dataclasses.replace(config, variant="full", name="depth.no-depth")
    result = train_model(data, out, config, progress=progress, report=not without_depth)
    if not without_depth and calibrate_on is not None:
        # Its 90 % intervals on single samples, as the stream reads: a calibration campaign
        # of its own at uniform depths (training.calibration_campaign).
        calibrate_on_campaign(result.onnx_path, data, load_dataset(calibrate_on),
                              confidence=DEPTH_CONFIDENCE)
    elif not without_depth:
        # Its 90 % intervals, on its own held-out trials of both campaigns (training.intervals).
        calibrate_model(result.onnx_path, data)
    m = result.sidecar["metrics"]["test"]
    print(f"depth: {result.onnx_path}, test mean joint error {m['total_mean_mm']:.3f} mm "
          f"({len(data.trials)} trials), {time.perf_counter() - t0:.1f} s")
    return result.onnx_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True,
                        help="a campaign at uniform depths (sim-dataset --depths uniform)")
    parser.add_argument("--also", type=Path, help="a campaign at the sections to add")
    parser.add_argument("--out", type=Path, default=Path("models"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--without-depth", action="store_true",
                        help="the ablation: the same recipe and data without the depth input")
    parser.add_argument("--calibrate-on", type=Path,
                        help="calibrate the 90 %% intervals on this campaign of single samples "
                             "(sim-dataset --depths uniform --samples-per-step 1, a seed of its "
                             "own) instead of the held-out trials of --data")
    args = parser.parse_args(argv)
    try:
        import torch  # noqa: F401
    except ImportError:
        from cdmsense.training.train import TRAIN_EXTRA_HINT

        print(TRAIN_EXTRA_HINT, file=sys.stderr)
        return 2
    build_depth(args.data, args.out, also=args.also, seed=args.seed, progress=not args.quiet,
                without_depth=args.without_depth, calibrate_on=args.calibrate_on)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
