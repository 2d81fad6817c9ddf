"""The scan intervals' alternatives, side by side (docs/training.md, "What else was tried").

Each alternative is a radius ``c_k(group) · σ_k · f(row)`` with the per-joint split-conformal
factors ``c_k`` calibrated on the same held-out calibration campaigns as the shipped one
(:mod:`cdmsense.training.scan_intervals`), then scored on the same fresh campaigns, every shown
row and the rows after a level's sweep, 95 % CI by trial:

* the covariance alone (``f = 1``, one group: the first calibration);
* adaptive noise from the filter's consistency (``f = √(mean NIS of its latest updates)``);
* Mondrian over the phase alone (``f = 1``, a group per phase);
* the opposite bend as the shape term, with and without the phase split (``θ₀`` by the
  shipped rule: :func:`~cdmsense.training.scan_intervals.choose`);
* the uneven bend without the phase split;
* the shipped one (the uneven bend and the phase, chosen by the rule).

``python -m cdmsense.training.scan_intervals_alternatives --model models/scan-fusion.json
--calibration CAL.zip ... --set NAME=FRESH.zip ... --out REPORT.json``
(docs/data/scan-intervals-alternatives.json, scripts/evaluate_scan_fusion.sh).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.intervals import INTERVAL_LEVEL, N_JOINTS
from cdmsense.shape.fusion import ReadingModel
from cdmsense.training.intervals import TARGET_COVERAGE
from cdmsense.training.scan_intervals import (
    DEFAULT_MAX_STEPS,
    ScoredRows,
    choose,
    joint_scales,
    named_campaign,
    radii_of_rows,
    row_radius_coverage,
    scan_trials,
    scored_rows,
)

FloatArray = npt.NDArray[np.float64]
REPORT_FORMAT = "cdmsense-scan-intervals-alternatives/1"
# A radius rule: calibrated on the calibration campaigns, it gives every row's radii.
Rule = Callable[[Sequence[ScoredRows]], Callable[[ScoredRows], FloatArray]]


def _nis_rule(campaigns: Sequence[ScoredRows]) -> Callable[[ScoredRows], FloatArray]:
    def factor(rows: ScoredRows) -> FloatArray:
        nis = np.where(np.isfinite(rows.nis_mean) & (rows.nis_mean > 0), rows.nis_mean, 1.0)
        return np.asarray(rows.sd_mm * np.sqrt(nis)[:, None])

    scale = joint_scales(np.concatenate([c.errors.errors for c in campaigns]),
                         np.concatenate([factor(c) for c in campaigns]))
    if any(v is None for v in scale):
        raise ValueError("too few calibration rows")
    return lambda rows: factor(rows) * np.asarray(scale, dtype=np.float64)


def _chosen_rule(feature: str, grid: Sequence[float | None], splits: Sequence[bool]) -> Rule:
    """The shipped rule (:func:`choose`) with ``feature`` (an attribute of ScoredRows) as the
    shape term, restricted to ``grid`` and ``splits``."""
    def as_uneven(rows: ScoredRows) -> ScoredRows:
        return dataclasses.replace(rows, uneven_rad=getattr(rows, feature))

    def rule(campaigns: Sequence[ScoredRows]) -> Callable[[ScoredRows], FloatArray]:
        chosen = choose([as_uneven(c) for c in campaigns], grid=grid, splits=splits)
        return lambda rows: radii_of_rows(chosen, as_uneven(rows))

    return rule


ALTERNATIVES: dict[str, Rule] = {
    "covariance alone": _chosen_rule("uneven_rad", (None,), (False,)),
    "adaptive noise (√ mean NIS)": _nis_rule,
    "Mondrian over the phase alone": _chosen_rule("uneven_rad", (None,), (True,)),
    "opposite bend": _chosen_rule("opposite_rad", (0.2, 0.1, 0.05, 0.02, 0.01), (False,)),
    "opposite bend + phase": _chosen_rule("opposite_rad", (0.2, 0.1, 0.05, 0.02, 0.01),
                                          (True,)),
    "uneven bend": _chosen_rule("uneven_rad", (0.2, 0.1, 0.05, 0.02, 0.01), (False,)),
    "uneven bend + phase": _chosen_rule("uneven_rad", (0.2, 0.1, 0.05, 0.02, 0.01), (True,)),
}


def compare(model_path: Path, calibration: Sequence[Path], sets: dict[str, Path], *,
            max_steps: int = DEFAULT_MAX_STEPS) -> dict[str, Any]:
    """Every alternative, calibrated on ``calibration``, scored on each fresh set."""
    model = ReadingModel.load(model_path)
    campaigns = [scored_rows(scan_trials(p), model, max_steps) for p in calibration]
    scored = {name: {part: scored_rows(scan_trials(p), model, max_steps, only_swept)
                     for part, only_swept in (("every_shown_row", False),
                                              ("after_a_sweep", True))}
              for name, p in sets.items()}
    out: dict[str, Any] = {}
    for label, rule in ALTERNATIVES.items():
        radii = rule(campaigns)
        out[label] = {name: {part: _slim(row_radius_coverage(rows, radii(rows)))
                             for part, rows in parts.items()}
                      for name, parts in scored.items()}
    return {"format": REPORT_FORMAT, "level": INTERVAL_LEVEL, "target": list(TARGET_COVERAGE),
            "calibration": [p.name for p in calibration],
            "sets": {name: p.name for name, p in sets.items()},
            # The filter's consistency per set: the median over the shown rows of the mean NIS
            # of its latest updates (cdmsense.shape.fusion.NIS_WINDOW).
            "nis_median": {name: round(float(np.nanmedian(parts["every_shown_row"].nis_mean)), 4)
                           for name, parts in scored.items()},
            "how": "each alternative's per-joint factors calibrated on the calibration "
                   "campaigns, scored on the fresh ones; 95 % CI: bootstrap by trial; a "
                   "property of the twin", "alternatives": out}


def _slim(cov: dict[str, Any]) -> dict[str, Any]:
    total = cov["total"]
    return {"coverage": total["coverage"], "ci95": total["ci95"],
            "n_trials": total["n_trials"], "radius_mm": cov["radius_mm"]}


def markdown(report: dict[str, Any]) -> str:
    """The docs' table (scripts/docs_tables.py)."""
    names = list(report["sets"])
    head = " | ".join(f"{n}: every row / after a sweep (%)" for n in names)
    lines = [f"| radius | {head} | median r90 joint 5, every row (mm): "
             + " / ".join(names) + " |", "|---|" + "---|" * len(names) + "---|"]
    for label, entry in report["alternatives"].items():
        cells = []
        for name in names:
            parts = [entry[name][p] for p in ("every_shown_row", "after_a_sweep")]
            cells.append(" / ".join(f"{100 * c['coverage']:.1f}" for c in parts))
        r5 = " / ".join(f"{entry[n]['every_shown_row']['radius_mm'][N_JOINTS - 1]:.2f}"
                        for n in names)
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {r5} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="models/scan-fusion.json")
    parser.add_argument("--calibration", type=Path, action="append", required=True,
                        help="a calibration scan campaign (repeatable; make model's)")
    parser.add_argument("--set", action="append", required=True, metavar="NAME=CAMPAIGN",
                        type=named_campaign, help="a fresh scan set (repeatable)")
    parser.add_argument("--out", type=Path, required=True, help="the report (JSON)")
    args = parser.parse_args(argv)
    sets = dict(args.set)
    try:
        report = compare(args.model, args.calibration, sets)
    except (OSError, ValueError) as exc:
        print(f"cdmsense scan_intervals_alternatives: {exc}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    print(markdown(report))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
