"""A model's 90 % intervals calibrated on a campaign of its own, never trained on (issue 15).

The shipped models' intervals (:mod:`cdmsense.training.intervals`) are calibrated on the
held-out trials of their training campaign, whose rows average ``samples_per_step`` serial
samples. The daemon streams *single* samples, whose noise is about √10 times larger, so a radius
calibrated on averaged rows is too tight on the stream (the depth model covered 82 % of single
samples at fresh uniform depths). The fix: calibrate on rows as the stream sees them — a small
campaign recorded like the model's training data (uniform depths for the depth model) but
one sample per row (``sim-dataset --samples-per-step 1``), with a seed of its own, none of whose
trials the model trained or validated on. Every trial of it is a calibration trial (the split is
by trial: the whole campaign is the calibration part), so the split-conformal guarantee holds
for new trials exchangeable with it: the fresh single-sample checks (seed 22 of
scripts/any_depth.sh).

Trials differ more than rows (the depth model's mean error per trial spreads by about a
third of its mean), so the pooled quantile of 15 calibration trials is itself a draw that can
land low; with ``confidence`` (``make model``: 0.9) the quantile is that percentile of the
pooled quantile over resamples of the calibration trials, by trial
(:func:`trial_bootstrap_quantile`): a fresh campaign falls short of the level for fewer draws
of the calibration trials (a bootstrap of 15 trials is itself rough: no exact guarantee).

The scale along the body is still each joint's mean error on the model's *training* trials
(:func:`~cdmsense.training.intervals.joint_scales`, fixed before calibrating); the quantile
comes from the calibration campaign's pooled scores
(:func:`~cdmsense.training.intervals.calibrate`).

``python -m cdmsense.training.calibration_campaign --model models/depth.onnx --train TRAIN
--calibration CAL`` rewrites the model's ``intervals`` block in place (``make model`` calls
:func:`calibrate_on_campaign` from ``build_depth --calibrate-on``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator.intervals import INTERVAL_LEVEL
from cdmsense.estimator.model import OnnxModel
from cdmsense.training.dataset import Dataset, Split, load_dataset
from cdmsense.training.intervals import (
    calibrate,
    conformal_radius,
    joint_scales,
    model_errors,
    write_intervals,
)
from cdmsense.training.stats import BOOTSTRAP_SEED, ErrorTable

BOOTSTRAP_REPLICATES = 400
DEPTH_CONFIDENCE = 0.9  # make model's choice for the depth model (build_depth --calibrate-on)


def trial_bootstrap_quantile(errors: ErrorTable, scales: Sequence[float | None], level: float,
                             confidence: float, replicates: int | None = None,
                             seed: int = BOOTSTRAP_SEED) -> float:
    """The ``confidence`` percentile, over resamples of the calibration *trials* (with
    replacement, each resample as many trials as there are), of the pooled split-conformal
    quantile of the scores ``error / scale``. Trials differ (a trial's mean error spreads by a
    third of the mean across the depth model's campaigns), so the pooled quantile of a few
    trials is itself a draw; this one falls short of the level for fewer draws of them."""
    scale = np.array([np.nan if s is None else s for s in scales], dtype=np.float64)
    scores = errors.errors / scale
    by_trial = [scores[errors.trial == t].reshape(-1) for t in np.unique(errors.trial)]
    rng = np.random.default_rng(seed)
    qs = []
    for _ in range(replicates or BOOTSTRAP_REPLICATES):
        pick = rng.integers(0, len(by_trial), len(by_trial))
        q = conformal_radius(np.concatenate([by_trial[i] for i in pick]), level)
        if q is not None:
            qs.append(q)
    if not qs:
        raise ValueError("no finite calibration scores")
    return float(np.percentile(qs, 100 * confidence))


def require_unseen(model: OnnxModel, calibration: Dataset) -> None:
    """ValueError when a trial of ``calibration`` is in the model's own split (trained,
    validated or tested on: then it is not held out), found by content."""
    sidecar = model.sidecar.raw
    split = Split.from_dict(sidecar["split"])
    digests: dict[str, str] = (sidecar.get("dataset") or {}).get("trial_digests") or {}
    seen = {digests[n] for n in (*split.train, *split.validation, *split.test) if n in digests}
    reused = [t.name for t in calibration.trials if t.digest in seen]
    if reused:
        raise ValueError(f"{calibration.path}: trial(s) {', '.join(reused[:3])} are in "
                         f"{model.name}'s own split; calibrate on a campaign it never saw")


def calibrate_on_campaign(onnx_path: Path, train_data: Dataset, calibration: Dataset,
                          level: float = INTERVAL_LEVEL,
                          confidence: float | None = None) -> dict[str, Any]:
    """Calibrate ``onnx_path``'s intervals on every trial of ``calibration`` (scales from its
    training trials in ``train_data``) and write them into its sidecar. Raises ValueError when
    a calibration trial is one the model trained or validated on (then it is not held out)."""
    model = OnnxModel(onnx_path)
    split = Split.from_dict(model.sidecar.raw["split"])
    require_unseen(model, calibration)
    scales = joint_scales(model_errors(model, train_data.subset(split.train)))
    errors = model_errors(model, calibration.trials)
    block = calibrate(errors, scales, level)
    if confidence is not None:
        q = trial_bootstrap_quantile(errors, scales, level, confidence)
        block["radius_mm"] = [None if r is None or s is None else round(q * s, 4)
                              for r, s in zip(block["radius_mm"], scales, strict=True)]
        block["pooled_quantile"] = block["quantile"]
        block["quantile"] = round(q, 5)
        block["confidence_over_trials"] = confidence
        block["method"] += (f"; the quantile is the {100 * confidence:.0f}th percentile of that "
                            f"quantile over {BOOTSTRAP_REPLICATES} resamples of the calibration "
                            f"trials (by trial), so that a fresh campaign's coverage falls short "
                            f"of {100 * level:.0f} % for fewer draws of the calibration trials")
    spec = ((calibration.manifest or {}).get("campaign") or {}).get("spec") or {}
    block["calibration"]["digests"] = [t.digest for t in calibration.trials]
    block["calibration"]["parts"] = ["a calibration campaign of its own"]
    block["calibration"]["campaign"] = {
        "path": Path(calibration.path).name, "trials": len(calibration.trials),
        "content_sha256": calibration.content_sha256,
        "samples_per_step": spec.get("samples_per_step"), "depths": spec.get("depths")}
    write_intervals(onnx_path, block)
    return block


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="the ONNX model to calibrate")
    parser.add_argument("--train", type=Path, required=True,
                        help="its training campaign (for the per-joint scale)")
    parser.add_argument("--also", type=Path,
                        help="the campaign build_depth added to it (--also), if any")
    parser.add_argument("--calibration", type=Path, required=True,
                        help="a campaign it never saw, recorded as the stream reads "
                             "(sim-dataset --samples-per-step 1)")
    parser.add_argument("--confidence", type=float, default=DEPTH_CONFIDENCE,
                        help="hold the level with this confidence over which trials "
                             "calibrated it (a by-trial bootstrap of the quantile); 0: the "
                             "pooled split-conformal quantile [0.9]")
    args = parser.parse_args(argv)
    if not 0 <= args.confidence < 1:
        parser.error("--confidence is in [0, 1)")
    from cdmsense.training.build_depth import merged

    try:
        train = merged(load_dataset(args.train),
                       load_dataset(args.also) if args.also is not None else None)
        block = calibrate_on_campaign(args.model, train, load_dataset(args.calibration),
                                      confidence=args.confidence or None)
    except (OSError, ValueError) as exc:
        print(f"cdmsense calibration_campaign: {exc}", file=sys.stderr)
        return 1
    print(f"{args.model.name}: r90 {block['radius_mm']} mm on "
          f"{len(block['calibration']['trials'])} calibration trials")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
