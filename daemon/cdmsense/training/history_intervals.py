"""90 % intervals for the history model (issue 15, item 4), calibrated on its held-out trials.

The history model (:mod:`~cdmsense.training.history_tcn`, run by
:class:`~cdmsense.estimator.state.HistoryOnnxModel`) takes a state beside the four readings, so
it cannot be scored by :func:`cdmsense.training.intervals.model_errors`; everything else is the
same split-conformal calibration as the other shipped models (:mod:`~cdmsense.training.intervals`):

* its rows are scored the way its own evaluation scores them (``history_eval``): each trial fed
  row by row in order from no history, the state kept after every row
  (:meth:`HistoryOnnxModel.predict_sequence`), one :class:`~cdmsense.training.stats.ErrorTable`;
* the per-joint scale is its mean error on the split's *training* trials, the conformal
  quantile comes from its *validation and test* trials (whole trials of its training campaign
  the gradient never saw), and the block goes into ``models/history.json`` under
  ``"intervals"`` (the ONNX file is not touched);
* the check is a fresh mixed-pattern campaign (scripts/evaluate_history.sh's, seed 7), with
  the coverage per row class too (bending, straightening, after a reversal, partial cycles:
  where the history model is meant to win), 95 % intervals by trial.

The radii hold for rows as the model was trained and scored on (readings averaged over a row's
samples); the daemon streams single samples between the rows its state keeps, whose noise
the calibration does not see (docs/training.md, "History model's intervals").

``python -m cdmsense.training.history_intervals calibrate --model models/history.onnx --data
MIXED`` recalibrates in place (``make model`` runs it after training); ``check --model
models/history.onnx --fresh FRESH --out docs/data/intervals-history.json`` writes the coverage
report; scripts/history_intervals.sh does both and the docs' tables.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator.intervals import INTERVAL_LEVEL, radii_of
from cdmsense.estimator.sidecar import ModelError
from cdmsense.estimator.state import HistoryOnnxModel
from cdmsense.training.dataset import Dataset, Split, Trial, load_dataset, targets_of
from cdmsense.training.intervals import (
    CALIBRATION_PARTS,
    TARGET_COVERAGE,
    calibrate,
    coverage,
    coverage_markdown,
    joint_scales,
    write_coverage,
    write_intervals,
)
from cdmsense.training.stats import ErrorTable, error_table

SCORED_HOW = ("each trial fed row by row in order from no history, the state kept after every "
              "row (HistoryOnnxModel.predict_sequence, as history_eval scores it)")
ROW_CLASSES: tuple[str, ...] = ("straighten", "bend", "after_reversal", "partial", "all")


def history_errors(model: HistoryOnnxModel, trials: Sequence[Trial]) -> ErrorTable:
    """The model's per-row errors (mm) of its section's joint, every trial fed from no history."""
    if not trials:
        raise ValueError("no trials to score")
    preds = np.concatenate([model.predict_sequence(t.inputs) for t in trials])
    phases = [p for t in trials for p in (t.phase or ("unknown",) * t.rows)]
    return error_table([t.name for t in trials], [t.section for t in trials],
                       [t.rows for t in trials], phases, targets_of(list(trials), "fast"),
                       preds, full=False)


def held_out_trials(sidecar: dict[str, Any], data: Dataset,
                    parts: Sequence[str] = CALIBRATION_PARTS) -> list[Trial]:
    """The split's ``parts`` trials found in ``data`` by content; ValueError unless every one
    is there (another campaign would calibrate on trials the model may have trained on)."""
    split = Split.from_dict(sidecar["split"])
    digests: dict[str, str] = (sidecar.get("dataset") or {}).get("trial_digests") or {}
    by_digest = {t.digest: t for t in data.trials}
    names = [n for part in parts for n in getattr(split, part)]
    missing = [n for n in names if digests.get(n) not in by_digest]
    if not names or missing:
        raise ValueError(f"{data.path}: the model's {'/'.join(parts)} trials "
                         f"{', '.join(missing or names) or '(none)'} are not in it (by content); "
                         "calibrate on the model's own training campaign, rebuilt as make "
                         "model makes it")
    return [by_digest[digests[n]] for n in names]


def calibrate_history(onnx_path: Path, data: Dataset,
                      level: float = INTERVAL_LEVEL) -> dict[str, Any]:
    """Calibrate the history model at ``onnx_path`` on its held-out trials in ``data`` and
    write the block into its sidecar (every other key, and the ONNX file, untouched)."""
    model = HistoryOnnxModel(onnx_path)
    raw = model.sidecar.raw
    train = held_out_trials(raw, data, ("train",))
    held = held_out_trials(raw, data)
    block = calibrate(history_errors(model, held), joint_scales(history_errors(model, train)),
                      level)
    block["calibration"]["digests"] = [t.digest for t in held]
    block["calibration"]["parts"] = list(CALIBRATION_PARTS)
    block["calibration"]["scored"] = SCORED_HOW
    write_intervals(onnx_path, block)
    return block


def class_masks(trials: Sequence[Trial]) -> dict[str, np.ndarray]:
    """Each row class's mask over the stacked rows of ``trials`` (history_eval's classes)."""
    from cdmsense.training.history_eval import row_classes

    per_trial = [row_classes(t) for t in trials]
    return {c: np.concatenate([m[c] for m in per_trial]) for c in ROW_CLASSES}


def history_coverage(model: HistoryOnnxModel, trials: Sequence[Trial]) -> dict[str, Any] | None:
    """Coverage of the model's intervals on ``trials`` minus its calibration trials, pooled and
    per row class (None when it has no intervals)."""
    radii = radii_of(model.sidecar.raw, model.name)
    if radii is None:
        return None
    block = model.sidecar.raw.get("intervals") or {}
    used = set((block.get("calibration") or {}).get("digests") or [])
    scored = [t for t in trials if t.digest not in used]
    if not scored:
        return {"note": "every trial here calibrated the intervals: no coverage to report"}
    errors = history_errors(model, scored)
    out = coverage(errors, radii)
    out["by_class"] = {}
    for name, mask in class_masks(scored).items():
        if mask.any():
            part = coverage(errors.where(mask), radii)
            out["by_class"][name] = part["total"]
    out["note"] = f"{len(scored)} trial(s) not used to calibrate; {SCORED_HOW}"
    return out


def coverage_report(onnx_path: Path, fresh: Dataset) -> dict[str, Any]:
    """The coverage report (intervals.coverage_report's format, one model) on ``fresh``."""
    model = HistoryOnnxModel(onnx_path)
    cov = history_coverage(model, fresh.trials)
    return {"format": "cdmsense-coverage/1", "level": INTERVAL_LEVEL,
            "target": list(TARGET_COVERAGE),
            "fresh": fresh.describe() | {"trial_digests": None},
            "how": "every trial of a fresh mixed-pattern campaign (partial cycles, reversals, "
                   "holds) the history model never trained, validated or was calibrated on, "
                   f"{SCORED_HOW}; coverage = share of joints within r90 of their estimate, "
                   "95 % CI: bootstrap by trial within sections (2000 replicates)",
            "models": [{"model": model.name, "variant": model.sidecar.variant,
                        "coverage": cov}]}


CLASS_LABELS = {"straighten": "straightening rows", "bend": "bending rows",
                "after_reversal": "5 rows after a reversal", "partial": "partial-cycle trials",
                "all": "every row"}


def classes_markdown(report: dict[str, Any]) -> str:
    """Coverage per row class (docs/training.md's table, through scripts/docs_tables.py)."""
    lines = ["| model | rows | coverage [95 % CI over trials] | rows scored | trials |",
             "|---|---|---|---|---|"]
    for row in report["models"]:
        for name, part in ((row["coverage"] or {}).get("by_class") or {}).items():
            ci = part["ci95"]
            got = "–" if part["coverage"] is None else f"{100 * part['coverage']:.1f} %" + (
                f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else "")
            lines.append(f"| {row['model']} | {CLASS_LABELS.get(name, name)} | {got} | "
                         f"{part['n_rows']} | {part['n_trials']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="calibrate the history model's 90 % joint intervals, or check them")
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("calibrate", help="(re)calibrate in place on the model's held-out "
                                         "trials (writes only the sidecar's intervals)")
    c.add_argument("--model", type=Path, default=Path("models/history.onnx"),
                   help="the history model [models/history.onnx]")
    c.add_argument("--data", type=Path, required=True,
                   help="its training campaign (make model's mixed-pattern one, seed SEED+2)")
    k = sub.add_parser("check", help="coverage on a fresh campaign (never calibrates)")
    k.add_argument("--model", type=Path, default=Path("models/history.onnx"),
                   help="the history model [models/history.onnx]")
    k.add_argument("--fresh", type=Path, required=True,
                   help="a fresh mixed-pattern campaign (evaluate_history.sh's, seed 7)")
    k.add_argument("--out", type=Path, default=Path("docs/data/intervals-history.json"),
                   help="the report (and a .md beside it) [docs/data/intervals-history.json]")
    args = parser.parse_args(argv)
    try:
        if args.command == "calibrate":
            block = calibrate_history(args.model, load_dataset(args.data))
            print(f"{args.model.name}: r90 {block['radius_mm']} mm (quantile "
                  f"{block['quantile']}) on {len(block['calibration']['trials'])} held-out "
                  f"trials")
        else:
            report = coverage_report(args.model, load_dataset(args.fresh))
            write_coverage(report, args.out)
            print(coverage_markdown(report))
            print(classes_markdown(report))
    except (OSError, ValueError, ModelError) as exc:
        print(f"cdmsense history intervals: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
