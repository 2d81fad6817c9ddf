"""Where is a stateless model's error, and how much of it could any history see? (issue 15, 2)

Before a history-aware model is asked to win, this measures what there is to win. On every trial
of a fresh campaign, the stateless model's residual ``e = estimate - truth`` (2-D, mm) per row is
split three ways:

* **trial offset**: each trial's mean residual vector. It is constant over the trial, so no
  model of the readings' past can tell it from the trial's true shape (its cause is the trial's
  own mechanics: where the strip came to rest, the slack drawn for that placement);
* **history-predictable**: what a regression on descriptors of the readings' past explains of
  the rest, cross-validated *by trial* (fitted on the other folds' trials, scored on unseen
  ones). The descriptors are all observable in the daemon (from the encoders' difference
  ``E_R - E_L``, the bend, which carries no ADC noise; leave-one-trial-out, ridge on
  standardised descriptors): the direction of the last move, rows
  since the last reversal (with decays over 1..30 rows: creep), the displacement since it, the
  last sweep's amplitude, each also times the bend;
* **the remainder**: neither (noise, and whatever the twin draws per row).

It prints the mean error and the signed residual along the bend by direction, by rows since a
reversal and by sweep amplitude, so where the error sits is visible, and the shares of the mean
squared error. ``python -m cdmsense.training.history_residuals --fresh FRESH --model M.onnx``
(the stateless model); ``--out`` writes the JSON the docs' table is made from.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.training.dataset import Trial, load_dataset, targets_of

FloatArray = npt.NDArray[np.float64]
TrialPredict = Callable[[Trial], FloatArray]

RIDGE = 1.0  # per row, on standardised descriptors (less shrinkage: worse out of trial)
DECAY_ROWS: tuple[float, ...] = (1.0, 3.0, 10.0, 30.0)
SINCE_BINS: tuple[int, ...] = (0, 2, 5, 10, 20, 40, 10**9)
MOVE_EPS = 1e-6  # mm of E_R - E_L: smaller changes are a hold


def past_descriptors(x: FloatArray) -> FloatArray:
    """Per row, from the readings up to it only (causal): direction of the last move (±1, 0
    before any), rows since the last reversal, displacement since it and the last sweep's
    amplitude (mm of ``E_R - E_L``), their decays and products with the bend."""
    u = np.asarray(x, dtype=np.float64)[:, 3] - np.asarray(x, dtype=np.float64)[:, 2]
    n = len(u)
    direction = np.zeros(n)
    since = np.zeros(n)
    disp = np.zeros(n)
    amp = np.zeros(n)
    last_dir = 0.0
    rev_u = u[0] if n else 0.0
    rev_at = 0
    last_amp = 0.0
    for i in range(1, n):
        step = u[i] - u[i - 1]
        move = 0.0 if abs(step) <= MOVE_EPS else float(np.sign(step))
        if move != 0.0 and move != last_dir:
            if last_dir != 0.0:
                last_amp = abs(u[i - 1] - rev_u)
            rev_u, rev_at, last_dir = u[i - 1], i - 1, move
        direction[i] = last_dir
        since[i] = i - rev_at
        disp[i] = u[i] - rev_u
        amp[i] = last_amp
    cols = [direction, np.log1p(since), disp, amp, direction * amp]
    cols += [direction * np.exp(-since / tau) for tau in DECAY_ROWS]
    base = np.stack(cols, axis=1)
    bend = u[:, None] / 10.0  # the present bend (not centred on the trial: that is the future)
    return np.concatenate([base, base * bend, np.ones((n, 1))], axis=1)


def descriptors_by_trial(trials: Sequence[Trial]) -> list[FloatArray]:
    return [past_descriptors(t.inputs) for t in trials]


def _ridge(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ridge on standardised descriptors (the constant column kept as is): (coef, mu, sd)."""
    mu, sd = a.mean(axis=0), a.std(axis=0)
    const = sd == 0
    mu[const], sd[const] = 0.0, 1.0
    z = (a - mu) / sd
    g = z.T @ z
    coef = np.linalg.solve(g + RIDGE * len(z) * np.eye(len(g)), z.T @ b)
    return np.asarray(coef), mu, sd


def _trial_line(x: FloatArray, r: FloatArray) -> FloatArray:
    u = np.asarray(x, dtype=np.float64)[:, 3] - np.asarray(x, dtype=np.float64)[:, 2]
    a = np.stack([np.ones_like(u), u], axis=1)
    coef, *_ = np.linalg.lstsq(a, r, rcond=None)
    return np.asarray(a @ coef)


def in_sample_fit(features: list[FloatArray], targets: list[FloatArray]) -> list[FloatArray]:
    """The ridge fitted on every trial and scored on the same ones: an optimistic bound."""
    coef, mu, sd = _ridge(np.concatenate(features), np.concatenate(targets))
    return [((f - mu) / sd) @ coef for f in features]


def cross_validated_fit(features: list[FloatArray], targets: list[FloatArray],
                        folds: int | None = None, seed: int = 0) -> list[FloatArray]:
    """Each trial's predicted targets from a ridge fitted on the other folds' trials
    (``folds`` None: leave one trial out)."""
    folds = len(features) if folds is None else folds
    order = np.random.default_rng(seed).permutation(len(features))
    fold_of = np.empty(len(features), dtype=int)
    fold_of[order] = np.arange(len(features)) % folds
    out: list[FloatArray] = [np.zeros_like(t) for t in targets]
    for k in range(folds):
        train = [i for i in range(len(features)) if fold_of[i] != k]
        test = [i for i in range(len(features)) if fold_of[i] == k]
        if not train or not test:
            continue
        coef, mu, sd = _ridge(np.concatenate([features[i] for i in train]),
                              np.concatenate([targets[i] for i in train]))
        for i in test:
            out[i] = ((features[i] - mu) / sd) @ coef
    return out


def _binned(values: FloatArray, err: FloatArray, along: FloatArray, edges: Sequence[float],
            labels: Sequence[str]) -> list[dict[str, Any]]:
    rows = []
    for lo, hi, label in zip(edges[:-1], edges[1:], labels, strict=True):
        m = (values >= lo) & (values < hi)
        if m.any():
            rows.append({"bin": label, "rows": int(m.sum()), "mean_mm": float(err[m].mean()),
                         "signed_along_bend_mm": float(along[m].mean())})
    return rows


def analyse(trials: Sequence[Trial], predict: TrialPredict, name: str) -> dict[str, Any]:
    """The decomposition and the binned tables for one predictor on ``trials``."""
    residuals = [predict(t) - targets_of([t], "fast") for t in trials]
    feats = descriptors_by_trial(trials)
    offsets = [np.broadcast_to(r.mean(axis=0), r.shape) for r in residuals]
    within = [r - o for r, o in zip(residuals, offsets, strict=True)]
    # Each trial's own offset and gain in the bend (a per-trial least-squares line in
    # E_R - E_L): also constant over the trial, so no history of its readings sees it either.
    affine = [_trial_line(t.inputs, r) for t, r in zip(trials, residuals, strict=True)]
    hist_all = cross_validated_fit(feats, residuals)
    hist_within = cross_validated_fit(feats, within)
    hist_in_sample = in_sample_fit(feats, residuals)
    phase = [np.asarray(t.phase if t.phase is not None else ("?",) * t.rows) for t in trials]

    def share(mask_of: Callable[[int], npt.NDArray[np.bool_]]) -> dict[str, Any]:
        def cat(parts: list[FloatArray]) -> FloatArray:
            return np.concatenate([p[mask_of(i)] for i, p in enumerate(parts)])
        r, w = cat(residuals), cat(within)
        ha, hw = cat(hist_all), cat(hist_within)
        mse = float((r ** 2).sum(axis=1).mean())
        left_offset = float((w ** 2).sum(axis=1).mean())
        left_affine = float(((r - cat(affine)) ** 2).sum(axis=1).mean())
        left_history = float(((r - ha) ** 2).sum(axis=1).mean())
        left_in_sample = float(((r - cat(hist_in_sample)) ** 2).sum(axis=1).mean())
        left_both = float(((w - hw) ** 2).sum(axis=1).mean())
        return {
            "rows": len(r), "mean_mm": float(np.linalg.norm(r, axis=1).mean()),
            "mse_mm2": mse,
            "share_trial_offset": 1.0 - left_offset / mse,
            "share_trial_offset_and_gain": 1.0 - left_affine / mse,
            "share_history_predictable": 1.0 - left_history / mse,
            "share_history_in_sample": 1.0 - left_in_sample / mse,
            "share_history_after_offset": 1.0 - left_both / left_offset if left_offset else 0.0,
            "mean_mm_if_offset_removed": float(np.linalg.norm(w, axis=1).mean()),
            "mean_mm_if_history_removed": float(np.linalg.norm(r - ha, axis=1).mean()),
        }

    def where(cls: str) -> Callable[[int], npt.NDArray[np.bool_]]:
        return lambda i: phase[i] == cls if cls != "all" else np.ones(trials[i].rows, bool)

    err = np.concatenate([np.linalg.norm(r, axis=1) for r in residuals])
    # The residual's signed component along the bend direction (x grows with the bend here):
    # its sign by direction of motion is the hysteresis a history model could remove.
    along = np.concatenate([r[:, 0] * np.sign(t.inputs[:, 3] - t.inputs[:, 2] + 1e-9)
                            for r, t in zip(residuals, trials, strict=True)])
    f = np.concatenate(feats)
    direction, since = f[:, 0], np.expm1(f[:, 1])
    amp = f[:, 3]
    per_trial = np.array([float(np.linalg.norm(o[0])) for o in offsets])
    return {
        "predictor": name, "trials": len(trials),
        "by_class": {c: share(where(c)) for c in ("straighten", "bend", "all")},
        "by_direction": _binned(direction, err, along, [-1.5, -0.5, 0.5, 1.5],
                                ["falling (straightening)", "no move yet", "rising (bending)"]),
        "by_rows_since_reversal": _binned(
            since, err, along, SINCE_BINS,
            [f"{a}-{b - 1}" if b < 10**9 else f"≥{a}" for a, b in pairwise(SINCE_BINS)]),
        "by_sweep_amplitude_mm": _binned(amp, err, along, [0, 1e-9, 4, 8, 12, 1e9],
                                         ["none yet", "<4", "4-8", "8-12", "≥12"]),
        "trial_offset_mm": {"mean": float(per_trial.mean()), "min": float(per_trial.min()),
                            "max": float(per_trial.max())},
    }


def markdown(report: dict[str, Any]) -> str:
    """The shares table: per predictor and row class, mean error and what explains its MSE."""
    lines = ["| predictor | rows | mean (mm) | MSE share: trial offset | MSE share: trial "
             "offset + gain | MSE share: history, fitted on these trials (optimistic) | MSE share: "
             "history-predictable on unseen trials | of the rest after offsets: "
             "history-predictable | mean if history-predictable part removed (mm) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for a in report["analyses"]:
        for cls, s in a["by_class"].items():
            lines.append(f"| {a['predictor']} | {cls} ({s['rows']}) | {s['mean_mm']:.3f} | "
                         f"{100 * s['share_trial_offset']:.1f} % | "
                         f"{100 * s['share_trial_offset_and_gain']:.1f} % | "
                         f"{100 * s['share_history_in_sample']:.1f} % | "
                         f"{100 * s['share_history_predictable']:.1f} % | "
                         f"{100 * s['share_history_after_offset']:.1f} % | "
                         f"{s['mean_mm_if_history_removed']:.3f} |")
    return "\n".join(lines)


def bins_markdown(report: dict[str, Any]) -> str:
    """Where the first predictor's error sits: by direction, rows since reversal, amplitude."""
    a = report["analyses"][0]
    lines = [f"| {a['predictor']}: rows by | bin | rows | mean error (mm) | signed residual "
             "along the bend (mm) |", "|---|---|---|---|---|"]
    for key, label in (("by_direction", "direction of the last move"),
                       ("by_rows_since_reversal", "rows since the last reversal"),
                       ("by_sweep_amplitude_mm", "last sweep's amplitude (mm of E_R-E_L)")):
        for b in a[key]:
            lines.append(f"| {label} | {b['bin']} | {b['rows']} | {b['mean_mm']:.3f} | "
                         f"{b['signed_along_bend_mm']:+.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from cdmsense.estimator.model import OnnxModel

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fresh", type=Path, required=True, help="a fresh campaign archive")
    parser.add_argument("--model", type=Path, action="append", required=True,
                        help="a stateless ONNX model (repeatable)")
    parser.add_argument("--out", type=Path, help="write the report JSON here")
    args = parser.parse_args(argv)
    trials = list(load_dataset(args.fresh).trials)
    analyses = []
    for path in args.model:
        model = OnnxModel(path)

        def predict(t: Trial, m: OnnxModel = model) -> FloatArray:
            return m.predict(t.inputs)

        analyses.append(analyse(trials, predict, model.name))
    report = {"fresh": str(args.fresh), "analyses": analyses,
              "twin_figures": "a property of the digital twin"}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(markdown(report))
    print()
    print(bins_markdown(report))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
