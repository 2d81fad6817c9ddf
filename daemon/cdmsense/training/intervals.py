"""Calibrated 90 % intervals for every joint estimate: split-conformal, by trial.

**Method.** The nonconformity score of a row's joint k is the Euclidean error (mm) of the
model's estimate of it divided by ``scale_k``, the joint's mean error on the *training* trials
(a fixed heteroscedastic scale: the error grows along the body). On *calibration trials* —
trials of the training campaign the gradient never saw (the split's validation and test
trials) — ``q`` is the ⌈(n + 1)·0.9⌉-th smallest of the n pooled scores (the split-conformal
quantile) and joint k's radius is ``r90_k = q · scale_k``: a circle of that radius around a new
estimate holds the true joint with probability ≥ 0.9 if the new row is exchangeable with the
calibration rows. Rows of one trial share its draws, so the unit that
is exchangeable is the trial, not the row; the calibration therefore takes *whole* trials
(never a row of a trained-on trial), and the check (:func:`coverage`) reports the fraction of
held-out joints inside their circle with a 95 % interval over *trials* (bootstrap by trial,
:func:`cdmsense.training.stats.summarise`).

**Why this and not an ensemble or a scale head.** (The full and depth models add a two-member
ensemble on top: :mod:`~cdmsense.training.partner_intervals`.) It needs no change to any
network: the same function calibrates every shipped model (paper, fast, full) and any later one
whose errors come as an :class:`~cdmsense.training.stats.ErrorTable` (the depth and history
models too), after training, in seconds; the daemon's per-estimate cost is one table lookup (an
ensemble of five would multiply the 20–60 µs inference by five; a quantile head needs retraining
and is itself uncalibrated until checked on held-out trials). Its guarantee is marginal per
joint (over bends and phases), which is what the target asks; a joint whose error grows with the
bend gets one radius that is loose when straight and tight when fully bent — stated in
docs/training.md.

``python -m cdmsense.training.intervals --model models/fast.onnx --data CAMPAIGN [--check FRESH]``
(re)calibrates models in place from their training campaign and, with ``--check``, writes the
coverage report; ``make model`` does both through :func:`calibrate_model` and
:func:`coverage_report`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.intervals import (
    INTERVAL_LEVEL,
    INTERVALS_FORMAT,
    N_JOINTS,
    partner_of,
    radii_of,
)
from cdmsense.estimator.model import OnnxModel
from cdmsense.training.dataset import Dataset, Split, Trial, load_dataset
from cdmsense.training.stats import BOOTSTRAP_SEED, ErrorTable, summarise

FloatArray = npt.NDArray[np.float64]
CALIBRATION_PARTS = ("validation", "test")
TARGET_COVERAGE = (0.85, 0.95)


def conformal_radius(scores: FloatArray, level: float = INTERVAL_LEVEL) -> float | None:
    """The split-conformal radius of ``scores`` (finite ones; None when there are none).

    The ⌈(n + 1)·level⌉-th smallest score; with too few scores for that rank (n < level/(1 −
    level), 9 at 90 %) the largest is taken, which under-covers by at most 1/(n + 1).
    """
    s = np.sort(np.asarray(scores, dtype=np.float64)[np.isfinite(scores)])
    n = s.size
    if n == 0:
        return None
    rank = min(n, math.ceil((n + 1) * level))
    return float(s[rank - 1])


def joint_scales(errors: ErrorTable) -> list[float | None]:
    """Each joint's mean error (mm) on the training trials: the shape of the radii along the
    body (fixed before calibrating, so the conformal guarantee is untouched)."""
    out: list[float | None] = []
    for k in range(N_JOINTS):
        col = errors.errors[:, k]
        col = col[np.isfinite(col)]
        out.append(float(col.mean()) if col.size and col.mean() > 0 else None)
    return out


def calibrate(errors: ErrorTable, scales: Sequence[float | None],
              level: float = INTERVAL_LEVEL) -> dict[str, Any]:
    """The sidecar's ``intervals`` block from the errors of held-out (calibration) trials.

    Scores are errors divided by their joint's scale (:func:`joint_scales` of the training
    trials); one conformal quantile ``q`` of every calibration row's score, pooled over the
    joints, gives ``radius_k = q · scale_k``. Pooling is what makes it work for the one-joint
    networks: their joint k is only scored on the trials at section k (about four calibration
    trials each in the shipped campaign), too few for a quantile of its own.
    """
    scale = np.array([np.nan if s is None else s for s in scales], dtype=np.float64)
    scores = errors.errors / scale
    q = conformal_radius(scores.reshape(-1), level)
    scored = np.isfinite(scores)
    radii = [None if q is None or not scored[:, k].any() else round(q * float(scale[k]), 4)
             for k in range(N_JOINTS)]
    rows = [int(scored[:, k].sum()) for k in range(N_JOINTS)]
    trials = [len(np.unique(errors.trial[scored[:, k]])) for k in range(N_JOINTS)]
    return {
        "format": INTERVALS_FORMAT, "level": level,
        "radius_mm": radii,
        "method": "split-conformal by trial of a per-joint scale: score = joint error / the "
                  "joint's mean training error; radius = the ⌈(n+1)·level⌉-th smallest of "
                  "the n pooled scores of calibration trials never trained on × the scale",
        "quantile": None if q is None else round(q, 5),
        "scale_mm": [None if s is None else round(float(s), 5) for s in scales],
        "calibration": {"trials": [errors.trial_names[i] for i in np.unique(errors.trial)],
                        "rows_per_joint": rows, "trials_per_joint": trials},
    }


def coverage(errors: ErrorTable, radii: Sequence[float | None] | FloatArray, *,
             replicates: int = 2000, seed: int = BOOTSTRAP_SEED) -> dict[str, Any]:
    """The fraction of scored joints inside their radius, per joint and pooled, each with its
    95 % interval over trials (bootstrap by trial within sections), and the radii used.

    ``radii``: one per joint (None: not scored), or an ``(rows, 5)`` array of each row's own
    (radii that follow the reading, :mod:`~cdmsense.training.partner_intervals`); the report's
    ``radius_mm`` is then each joint's median."""
    if isinstance(radii, np.ndarray):
        table = np.asarray(radii, dtype=np.float64)
        shown: list[float | None] = [round(float(np.nanmedian(table[:, k])), 4)
                                     for k in range(N_JOINTS)]
    else:
        table = np.array([[np.nan if r is None else float(r) for r in radii]])
        shown = list(radii)
    table = np.broadcast_to(table, errors.errors.shape)
    ok = np.isfinite(errors.errors) & np.isfinite(table)
    inside = np.full(errors.errors.shape, np.nan)
    inside[ok] = (errors.errors[ok] <= table[ok]).astype(np.float64)
    rng = np.random.default_rng(seed)
    strata = np.asarray(errors.trial_sections, dtype=np.int64)

    def part(values: FloatArray, trial: npt.NDArray[np.int64]) -> dict[str, Any]:
        s = summarise(values, trial, strata, rng, replicates)
        return {"coverage": s["mean_mm"], "ci95": s["ci95_mm"], "ci_method": s["ci_method"],
                "n_rows": s["n_rows"], "n_trials": s["n_trials"]}

    joints = [part(inside[:, k], errors.trial) for k in range(N_JOINTS)]
    total = part(inside.reshape(-1), np.repeat(errors.trial, N_JOINTS))
    lo, hi = TARGET_COVERAGE
    return {"level": INTERVAL_LEVEL, "radius_mm": shown, "joints": joints, "total": total,
            "target": list(TARGET_COVERAGE),
            "meets_target": total["coverage"] is not None and lo <= total["coverage"] <= hi}


# --- models -------------------------------------------------------------------------------


def model_errors(model: OnnxModel, trials: Sequence[Trial]) -> ErrorTable:
    """The model's per-row joint errors on ``trials`` (the evaluation's own scoring)."""
    from cdmsense.training.evaluate import errors_of

    return errors_of(trials, model.sidecar.variant, lambda x, s: model.predict(x))


def calibration_trials(model: OnnxModel, data: Dataset) -> list[Trial]:
    """The model's split's validation and test trials, found in ``data`` by content."""
    sc = model.sidecar.raw
    split = Split.from_dict(sc["split"])
    digests: dict[str, str] = (sc.get("dataset") or {}).get("trial_digests") or {}
    by_digest = {t.digest: t for t in data.trials}
    names = [n for part in CALIBRATION_PARTS for n in getattr(split, part)]
    found = [by_digest[digests[n]] for n in names if digests.get(n) in by_digest]
    if not found:
        raise ValueError(f"{data.path}: none of {model.name}'s held-out trials "
                         f"({', '.join(names) or 'none'}) is in it; calibrate on the model's "
                         f"own training campaign")
    return found


def calibrate_model(onnx_path: Path, data: Dataset,
                    level: float = INTERVAL_LEVEL) -> dict[str, Any]:
    """Calibrate ``onnx_path`` on its held-out trials in ``data`` and write the block into its
    sidecar (atomically; every other key untouched). Returns the block."""
    model = OnnxModel(onnx_path)
    trials = calibration_trials(model, data)
    split = Split.from_dict(model.sidecar.raw["split"])
    scales = joint_scales(model_errors(model, data.subset(split.train)))
    block = calibrate(model_errors(model, trials), scales, level)
    block["calibration"]["digests"] = [t.digest for t in trials]
    block["calibration"]["parts"] = list(CALIBRATION_PARTS)
    write_intervals(onnx_path, block)
    return block


def write_intervals(onnx_path: Path, block: dict[str, Any]) -> None:
    """Put an ``intervals`` block into a model's sidecar (atomically, every other key kept).

    A model that does not take the four inputs of :class:`OnnxModel` (a depth or history
    model) calibrates the same way: its own :class:`ErrorTable` on its training and held-out
    trials, :func:`joint_scales`, :func:`calibrate`, then this; list the calibration trials'
    digests in ``block["calibration"]["digests"]`` so ``evaluate`` never scores them."""
    path = onnx_path.with_suffix(".json")
    raw = json.loads(path.read_text())
    old = raw.get("intervals")
    if isinstance(old, dict) and "partner" in old and "partner" not in block:
        # Recalibrating the fixed radii keeps a partner rule (its floor is the same training
        # scale; training.partner_intervals): a new model comes with a new sidecar anyway.
        block = {**block, "partner": old["partner"]}
    raw["intervals"] = block
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(raw, indent=2, allow_nan=False) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def calibrated_digests(model: OnnxModel) -> set[str]:
    """Digests of the trials the model's intervals were calibrated on (never scored)."""
    block = model.sidecar.raw.get("intervals") or {}
    partner = block.get("partner") or {}
    return (set((block.get("calibration") or {}).get("digests") or [])
            | set((partner.get("calibration") or {}).get("digests") or []))


def model_coverage(model: OnnxModel, trials: Sequence[Trial]) -> dict[str, Any] | None:
    """Coverage of the model's intervals on ``trials`` minus its calibration trials; None
    when it has no intervals. ``note`` says what was scored."""
    radii = radii_of(model.sidecar.raw, model.name)
    if radii is None:
        return None
    used = calibrated_digests(model)
    scored = [t for t in trials if t.digest not in used]
    if not scored:
        return {"note": "every trial here calibrated the intervals: no coverage to report"}
    from cdmsense.training.partner_intervals import partner_radii

    rows = partner_radii(model, scored)  # radii that follow the reading, if it has a partner
    out = coverage(model_errors(model, scored), radii if rows is None else rows)
    out["radii"] = "fixed per joint" if rows is None else "per row, from the partner model"
    if rows is not None:
        rule = partner_of(model.sidecar.raw, model.name)
        out["partner"] = None if rule is None else {"model": rule.model,
                                                    "quantile": list(rule.quantile),
                                                    "floor_mm": list(rule.floor_mm)}
    out["note"] = (f"{len(scored)} trial(s) not used to calibrate"
                   + (f" ({len(trials) - len(scored)} calibration trial(s) left out)"
                      if len(scored) < len(trials) else ""))
    return out


def coverage_report(models: Sequence[Path], fresh: Dataset) -> dict[str, Any]:
    """Coverage of each model's intervals on every trial of a fresh campaign."""
    rows = []
    for path in models:
        model = OnnxModel(path)
        cov = model_coverage(model, fresh.trials)
        rows.append({"model": model.name, "variant": model.sidecar.variant, "coverage": cov})
    return {"format": "cdmsense-coverage/1", "level": INTERVAL_LEVEL,
            "target": list(TARGET_COVERAGE),
            "fresh": fresh.describe() | {"trial_digests": None},
            "how": "every trial of a campaign none of the models trained, validated or was "
                   "calibrated on; coverage = share of joints within r90 of their estimate, "
                   "95 % CI: bootstrap by trial within sections (2000 replicates)",
            "models": rows}


def coverage_markdown(report: dict[str, Any]) -> str:
    """The coverage table (docs/training.md's, through scripts/docs_tables.py)."""
    lines = ["| model | r90 per joint 1…5 (mm) | coverage, all joints [95 % CI] | "
             "per joint 1…5 (%) [95 % CI] | trials |", "|---|---|---|---|---|"]
    for row in report["models"]:
        cov = row["coverage"]
        if not cov or "total" not in cov:
            lines.append(f"| {row['model']} | – | no intervals | – | – |")
            continue
        t = cov["total"]
        ci = t["ci95"]
        radii = " / ".join("–" if r is None else f"{r:.2f}" for r in cov["radius_mm"])
        per = " / ".join(percent_cell(j) for j in cov["joints"])
        ci_text = f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else ""
        lines.append(f"| {row['model']} | {radii} | {100 * t['coverage']:.1f} %{ci_text} | "
                     f"{per} | {t['n_trials']} |")
    return "\n".join(lines)


def percent_cell(part: dict[str, Any]) -> str:
    """A coverage part as a table cell: ``91 [88, 94]`` (percent, its 95 % CI), ``–`` when empty."""
    if part["coverage"] is None:
        return "–"
    ci = part["ci95"]
    return f"{100 * part['coverage']:.0f}" + (f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"
                                              if ci else "")


def write_coverage(report: dict[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    fresh = report["fresh"]
    out.with_suffix(".md").write_text(
        "# Coverage of the 90 % joint intervals\n\n" + report["how"]
        + f" (`{Path(fresh['path']).name}`, {fresh['trials']} trials).\n\n"
        + coverage_markdown(report) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, action="append", required=True,
                        help="an ONNX model to calibrate (repeatable)")
    parser.add_argument("--data", type=Path, action="append", default=[],
                        help="its training campaign (repeatable, one per --model or one for all)")
    parser.add_argument("--no-calibrate", action="store_true",
                        help="keep the models' calibration; only report coverage (--check)")
    parser.add_argument("--check", type=Path, help="a fresh campaign to report coverage on")
    parser.add_argument("--out", type=Path, default=Path("models/intervals.json"),
                        help="where the coverage report goes (with --check)")
    args = parser.parse_args(argv)
    if args.no_calibrate and args.check is None:
        parser.error("--no-calibrate needs --check")
    if not args.no_calibrate and not args.data:
        parser.error("--data is required to calibrate (or --no-calibrate with --check)")
    datas = args.data if len(args.data) == len(args.model) else args.data[:1] * len(args.model)
    loaded: dict[Path, Dataset] = {}
    try:
        for model, data_path in zip(args.model, [] if args.no_calibrate else datas,
                                    strict=not args.no_calibrate):
            data = loaded.setdefault(data_path, load_dataset(data_path))
            block = calibrate_model(model, data)
            print(f"{model.name}: r90 {block['radius_mm']} mm on "
                  f"{len(block['calibration']['trials'])} calibration trials")
        if args.check is not None:
            report = coverage_report(args.model, load_dataset(args.check))
            write_coverage(report, args.out)
            print(coverage_markdown(report))
    except (OSError, ValueError) as exc:
        print(f"cdmsense intervals: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
