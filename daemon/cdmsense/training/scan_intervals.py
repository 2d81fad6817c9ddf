"""The scan joints' 90 % intervals: the filter's covariance, scaled per joint, split-conformal.

**Method.** The scan fusion's Kalman filter (:class:`~cdmsense.shape.fusion.CurvatureFilter`)
keeps a covariance of the notch-wise bend; propagated to the five joints (its linearised map from
the bends to the joints' positions, :meth:`~cdmsense.shape.fusion.CurvatureFilter.joint_sd_mm`)
it gives each joint's SD ``σ_k`` (mm, both axes together), which grows after a bend change
and shrinks as the sweep reads the body again. The filter's noise model is not the twin's
(readings share a trial's offsets, the reading model has bias), so ``σ_k`` alone is not a
calibrated radius. Nor is its error alike across shape families: the reading model is fitted on
evenly bent C-shapes, and where the profile departs from one (an S against a block, a bend
concentrated at one end) the fused joints are off by more than ``σ_k`` says; the filter's own
consistency does not show it (the normalised innovations of S-shape and tip-load scans are
alike). The radius (:class:`~cdmsense.shape.fusion_intervals.ScanIntervals`) is
``r90_k = c_k(phase) · σ_k · (1 + uneven / θ₀)``: ``uneven`` the fused profile's departure from
an even bend (:func:`~cdmsense.shape.fusion_intervals.uneven_bend_rad`, observable at run time),
``phase`` whether the sweep has read the whole body since the bend last changed (its deepest
reading past :data:`WHOLE_BODY_DEPTH_MM`), ``c_k(phase)`` the split-conformal quantile
(⌈(n + 1)·0.9⌉-th smallest) of the scores ``error_k / (σ_k · (1 + uneven / θ₀))`` over the
phase's rows of held-out scan trials (whole trials the reading model was not fitted on: the
split is by trial; Mondrian conformal over the phase). ``θ₀`` (or none) and whether to split by
phase are chosen from a short list (:data:`UNEVEN_SCALE_GRID`, the covariance alone first) as the
candidate whose calibration covers every calibration campaign (one shape family each) closest to
the level, on every shown row and on the rows after the body is read (:func:`choose`).
Scored rows are every row of a scan the daemon would show (the fusion has its sweep's
baseline), bent or straight, mid-sweep or after it: the marginal the dashboard's band needs.

**Check** (:func:`check_sets`): coverage of those radii on fresh scan campaigns (other seeds),
per joint and pooled, with 95 % intervals over trials (bootstrap by trial,
:func:`cdmsense.training.intervals.coverage`), on every shown row and on the rows after a
level's sweep. Figures of the digital twin when the trials come from it.

``python -m cdmsense.training.scan_intervals calibrate --model models/scan-fusion.json --data
CAL.zip [--data ...]`` writes the ``intervals`` block into the reading model;
``... check --model ... --set NAME=FRESH.zip ... --out docs/data/scan-intervals.json`` reports.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.intervals import INTERVAL_LEVEL, N_JOINTS
from cdmsense.shape.fusion import ReadingModel, ScanFusion
from cdmsense.shape.fusion_intervals import candidate_radii
from cdmsense.training.dataset import Trial, load_dataset
from cdmsense.training.intervals import (
    TARGET_COVERAGE,
    conformal_radius,
    coverage,
    percent_cell,
)
from cdmsense.training.scan_fusion import ROW_PERIOD_S, swept_rows
from cdmsense.training.stats import ErrorTable, error_table
from cdmsense.trials.scan_plan import SCAN_DEPTHS, SCAN_MAX_MM, SCAN_MIN_MM

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
SCAN_INTERVALS_FORMAT = "cdmsense-scan-intervals/1"
REPORT_FORMAT = "cdmsense-scan-intervals-report/1"
DEFAULT_MAX_STEPS = 1440
# Candidate θ₀ (rad of uneven bend that doubles the radius), least inflation first; None: none.
UNEVEN_SCALE_GRID: tuple[float | None, ...] = (None, 0.2, 0.1, 0.05, 0.02, 0.01)
# A sweep has read the whole body once a tip got past halfway from the scan's second-deepest
# stop to its deepest (trials/scan_plan.py, the daemon's scan mode: 1..86 mm in 12 stops).
WHOLE_BODY_DEPTH_MM = SCAN_MAX_MM - 0.5 * (SCAN_MAX_MM - SCAN_MIN_MM) / (SCAN_DEPTHS - 1)
TIE_GAP = 0.0025  # candidates this close (share of joints) are equally good: the first wins


@dataclasses.dataclass(frozen=True, slots=True)
class FusedTrial:
    """A trial played through the fusion row by row: the fused joints ``(rows, 5, 2)``, the
    filter's joint SDs ``(rows, 5)`` mm, the profile's uneven bend ``(rows,)`` rad, the deepest
    reading since the bend last changed ``(rows,)`` mm, and which rows the fusion had a baseline
    for (the rows the daemon would show)."""

    joints_mm: FloatArray
    sd_mm: FloatArray
    uneven_rad: FloatArray
    deepest_mm: FloatArray
    shown: BoolArray
    r90_mm: FloatArray | None  # the fusion's own radii (ScanFusion.r90_mm) when calibrated
    # Diagnostics for the alternatives (scan_intervals_alternatives): the opposite bend (rad)
    # and the mean NIS of the filter's latest updates, per row.
    opposite_rad: FloatArray
    nis_mean: FloatArray


def fuse_with_sd(trial: Trial, model: ReadingModel, *, max_steps: int = DEFAULT_MAX_STEPS
                 ) -> FusedTrial:
    """Play ``trial`` through the fusion row by row (causal, as ``scan_fusion.fuse_trial``)."""
    fusion = ScanFusion(model, max_steps=max_steps)
    steps = trial.signed_steps if trial.signed_steps is not None else np.zeros(trial.rows)
    joints = np.empty((trial.rows, N_JOINTS, 2))
    sd = np.empty((trial.rows, N_JOINTS))
    uneven = np.empty(trial.rows)
    deepest = np.empty(trial.rows)
    opposite = np.empty(trial.rows)
    nis = np.full(trial.rows, np.nan)
    shown = np.zeros(trial.rows, dtype=bool)
    calibrated = model.scan_intervals() is not None
    r90 = np.full((trial.rows, N_JOINTS), np.nan)
    for i, (rl, rr, el, er) in enumerate(trial.inputs):
        s = int(steps[i])
        shown[i] = fusion.observe(t_s=i * ROW_PERIOD_S, rl=float(rl), rr=float(rr),
                                  el_mm=float(el), er_mm=float(er), ma=max(s, 0), mb=max(-s, 0))
        joints[i] = fusion.joints_mm()
        sd[i] = fusion.filter.joint_sd_mm()
        uneven[i] = fusion.filter.uneven_bend_rad()
        deepest[i] = fusion.deepest_mm
        theta = fusion.filter.notch_rad()
        opposite[i] = min(float(theta[theta > 0].sum()), float(-theta[theta < 0].sum()))
        if fusion.filter.recent_nis:
            nis[i] = float(np.mean(fusion.filter.recent_nis))
        if calibrated:
            got = fusion.r90_mm()
            if got is not None:
                r90[i] = got
    return FusedTrial(joints, sd, uneven, deepest, shown, r90 if calibrated else None, opposite,
                      nis)


def scan_trials(path: Path) -> list[Trial]:
    """The scan trials of a campaign (refused without any)."""
    trials = [t for t in load_dataset(path).trials if t.pattern in (None, "scan")]
    if not trials:
        raise ValueError(f"{path}: no scan trials (record with --pattern scan)")
    return trials


@dataclasses.dataclass(frozen=True, slots=True)
class ScoredRows:
    """The scored rows of some scan trials: errors (an ErrorTable), the filter's joint SDs
    ``(rows, 5)`` mm, the uneven bend ``(rows,)`` rad, the deepest reading since the bend
    changed ``(rows,)`` mm, and the fusion's own radii ``(rows, 5)`` (None: uncalibrated)."""

    errors: ErrorTable
    sd_mm: FloatArray
    uneven_rad: FloatArray
    deepest_mm: FloatArray
    r90_mm: FloatArray | None
    opposite_rad: FloatArray
    nis_mean: FloatArray

    @property
    def whole_body_read(self) -> BoolArray:
        return np.asarray(self.deepest_mm >= WHOLE_BODY_DEPTH_MM)


def scored_rows(trials: Sequence[Trial], model: ReadingModel, max_steps: int,
            only_swept: bool = False) -> ScoredRows:
    """Per shown row (``only_swept``: and after its level's sweep): errors and covariates."""
    truth: list[FloatArray] = []
    pred: list[FloatArray] = []
    parts: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray | None, FloatArray,
                      FloatArray]] = []
    rows: list[int] = []
    for t in trials:
        fused = fuse_with_sd(t, model, max_steps=max_steps)
        keep = fused.shown & swept_rows(t) if only_swept else fused.shown
        truth.append(t.joints_mm[keep].reshape(-1, 2 * N_JOINTS))
        pred.append(fused.joints_mm[keep].reshape(-1, 2 * N_JOINTS))
        parts.append((fused.sd_mm[keep], fused.uneven_rad[keep], fused.deepest_mm[keep],
                      None if fused.r90_mm is None else fused.r90_mm[keep],
                      fused.opposite_rad[keep], fused.nis_mean[keep]))
        rows.append(int(keep.sum()))
    y = np.concatenate(truth)
    ok = np.all(np.isfinite(y), axis=1)
    errors = error_table([t.name for t in trials], [t.section for t in trials], rows,
                         ["bend"] * sum(rows), np.where(ok[:, None], y, np.nan),
                         np.concatenate(pred), True)
    r90s = [p[3] for p in parts]
    return ScoredRows(errors, np.concatenate([p[0] for p in parts]),
                      np.concatenate([p[1] for p in parts]),
                      np.concatenate([p[2] for p in parts]),
                      None if any(r is None for r in r90s)
                      else np.concatenate([r for r in r90s if r is not None]),
                      np.concatenate([p[4] for p in parts]), np.concatenate([p[5] for p in parts]))


def radii_of_rows(candidate: dict[str, Any], rows: ScoredRows) -> FloatArray:
    """A candidate rule's r90 (mm) for every scored row, ``(rows, 5)``."""
    return candidate_radii(candidate["scale"], candidate.get("scale_whole_body"),
                           candidate.get("uneven_scale_rad"),
                           candidate.get("whole_body_depth_mm"), rows.sd_mm, rows.uneven_rad,
                           rows.deepest_mm)


def _fit_candidate(errors: FloatArray, sd_mm: FloatArray, uneven_rad: FloatArray,
                   read: BoolArray, theta0: float | None, by_phase: bool,
                   level: float) -> dict[str, Any] | None:
    """One candidate's per-joint scales on the pooled calibration rows (per phase when
    ``by_phase``: ``read`` marks the rows after the whole body was read), or None when a joint
    or a phase has too few rows."""
    inflate = (np.ones(len(errors)) if theta0 is None
               else 1.0 + np.clip(uneven_rad, 0.0, None) / theta0)
    denom = sd_mm * inflate[:, None]
    if not by_phase:
        scale = joint_scales(errors, denom, level)
        if any(v is None for v in scale):
            return None
        return {"uneven_scale_rad": theta0, "scale": scale}
    before = joint_scales(errors[~read], denom[~read], level)
    after = joint_scales(errors[read], denom[read], level)
    if any(v is None for v in before + after):
        return None
    return {"uneven_scale_rad": theta0, "scale": before, "scale_whole_body": after,
            "whole_body_depth_mm": round(WHOLE_BODY_DEPTH_MM, 3)}


def choose(campaigns: Sequence[ScoredRows], grid: Sequence[float | None] = UNEVEN_SCALE_GRID,
           level: float = INTERVAL_LEVEL, splits: Sequence[bool] = (False, True)
           ) -> dict[str, Any]:
    """The calibration: for each candidate (``θ₀`` from ``grid`` × split by phase or not), the
    per-joint split-conformal scales over all calibration rows together, then its coverage of
    each campaign (one shape family each) on every row and on the rows after the whole body
    was read; the candidate whose worst of those is closest to ``level`` wins (within
    :data:`TIE_GAP` of it: the first, the least machinery). Returns the winner (the intervals
    block's keys) with every candidate's figures under ``"candidates"``."""
    pooled = (np.concatenate([c.errors.errors for c in campaigns]),
              np.concatenate([c.sd_mm for c in campaigns]),
              np.concatenate([c.uneven_rad for c in campaigns]),
              np.concatenate([c.whole_body_read for c in campaigns]))
    tried: list[dict[str, Any]] = []
    for by_phase in splits:
        for theta0 in grid:
            candidate = _fit_candidate(*pooled, theta0, by_phase, level)
            if candidate is None:
                continue
            got = []
            for rows in campaigns:
                inside = rows.errors.errors <= radii_of_rows(candidate, rows)
                ok = np.isfinite(rows.errors.errors)
                read = rows.whole_body_read[:, None] & ok
                got.append(float(inside[ok].mean()))
                if read.any():
                    got.append(float(inside[read].mean()))
            candidate["calibration_coverage"] = [round(c, 4) for c in got]
            candidate["worst_gap"] = round(max(abs(c - level) for c in got), 4)
            tried.append(candidate)
    if not tried:
        raise ValueError("too few calibration rows with ground truth for every joint")
    best_gap = min(c["worst_gap"] for c in tried)
    best = next(c for c in tried if c["worst_gap"] <= best_gap + TIE_GAP)
    return {**{k: v for k, v in best.items() if k not in ("calibration_coverage", "worst_gap")},
            "candidates": tried}


def joint_scales(errors: FloatArray, sd_mm: FloatArray,
                 level: float = INTERVAL_LEVEL) -> list[float | None]:
    """Per joint, the split-conformal quantile of ``error / σ`` over the calibration rows
    (``errors`` and ``sd_mm`` both ``(rows, 5)``; rows with a non-finite error or σ ≤ 0 skipped)."""
    out: list[float | None] = []
    for k in range(errors.shape[1]):
        e, s = errors[:, k], sd_mm[:, k]
        ok = np.isfinite(e) & np.isfinite(s) & (s > 0)
        q = conformal_radius(e[ok] / s[ok], level)
        out.append(None if q is None else round(q, 5))
    return out


def _twin_summary(twin: dict[str, Any] | None) -> dict[str, Any] | None:
    """What shapes a twin campaign had: its profile and its loads (not every parameter)."""
    if not twin:
        return None
    params = twin.get("params") or {}
    return {"profile": twin.get("profile"),
            **{k: params.get(k) for k in ("obstacle_mm", "tip_load_n", "tip_load_sigma_n")}}


def calibrate_reading_model(model_path: Path, calibration: Sequence[Path], *,
                            max_steps: int = DEFAULT_MAX_STEPS) -> dict[str, Any]:
    """Calibrate the reading model's scan-joint intervals on every scan trial of
    ``calibration`` (campaigns the model was not fitted on) and write them into it."""
    model = ReadingModel.load(model_path)
    fitted = {d.get("content_sha256") for d in
              (model.trained_on.get("datasets") or []) if isinstance(d, dict)}  # type: ignore[attr-defined]
    trials: list[Trial] = []
    campaigns: list[ScoredRows] = []
    sources = []
    for path in calibration:
        ds = load_dataset(path)
        if ds.content_sha256 in fitted:
            raise ValueError(f"{path}: the reading model was fitted on it; calibrate on "
                             f"held-out scan trials")
        found = scan_trials(path)
        trials.extend(found)
        campaigns.append(scored_rows(found, model, max_steps))
        sources.append({"path": path.name, "content_sha256": ds.content_sha256,
                        "trials": len(found), "twin": _twin_summary(ds.describe()["twin"])})
    chosen = choose(campaigns)
    candidates = chosen.pop("candidates")
    alone = next(c for c in candidates
                 if c["uneven_scale_rad"] is None and "scale_whole_body" not in c)
    block: dict[str, Any] = {
        "format": SCAN_INTERVALS_FORMAT, "level": INTERVAL_LEVEL,
        # The covariance alone (scale × SD): what a reader from before "radius" streams.
        "scale": alone["scale"],
        "radius": chosen,
        "candidates": candidates,
        "method": "radius: r90_k = scale_k × SD_k × (1 + uneven / uneven_scale_rad): SD_k "
                  "the filter's SD of joint k (its notch covariance propagated to the joint), "
                  "uneven the fused profile's departure from an even bend (rad); scale_k = "
                  "scale_whole_body_k once the sweep's deepest reading since the bend changed "
                  "passed whole_body_depth_mm (when present), each the ⌈(n+1)·level⌉-th "
                  "smallest of the n scores error_k / (SD_k × (1 + uneven / uneven_scale_rad)) "
                  "of that phase's shown rows of held-out scan trials; uneven_scale_rad (null: "
                  "no inflation) and the phase split: the candidate whose calibration covers "
                  "each calibration campaign closest to the level; scale (outside radius): "
                  "the covariance alone, r90_k = scale_k × SD_k, over every shown row",
        "calibration": {"datasets": sources, "trials": len(trials),
                        "rows": int(sum(np.isfinite(c.errors.errors[:, 0]).sum()
                                        for c in campaigns))},
    }
    data = json.loads(model_path.read_text())
    data["intervals"] = block
    model_path.write_text(json.dumps(data, indent=2) + "\n")
    return block


def row_radius_coverage(scored: ScoredRows, r90: FloatArray) -> dict[str, Any]:
    """Coverage of the scored rows' joints by their own rows' radii, with the median radii."""
    errors = scored.errors
    # Row-wise radii: each error relative to its own row's radius, against a radius of 1.
    out = coverage(dataclasses.replace(errors, errors=errors.errors / r90), [1.0] * N_JOINTS)
    out["radius_mm"] = [round(float(np.median(r90[:, k])), 4) for k in range(N_JOINTS)]
    out["radius_note"] = "median r90 per joint over the scored rows (it varies row by row)"
    return out


def _covariance_alone(model: ReadingModel) -> dict[str, Any] | None:
    """The calibration's candidate of the covariance alone (no inflation, no phase split), when
    it chose another: the "before" beside the shipped radii, calibrated on the same rows."""
    intervals = model.scan_intervals()
    if intervals is None or (intervals.uneven_scale_rad is None
                             and intervals.scale_whole_body is None):
        return None
    for entry in (model.intervals or {}).get("candidates") or []:  # type: ignore[attr-defined]
        if (isinstance(entry, dict) and entry.get("uneven_scale_rad") is None
                and entry.get("scale_whole_body") is None and isinstance(entry.get("scale"), list)):
            return entry
    return None


def _set_entry(trials: Sequence[Trial], model: ReadingModel, before: dict[str, Any] | None,
               max_steps: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    alone: dict[str, Any] = {}
    for key, only_swept in (("every_shown_row", False), ("after_a_sweep", True)):
        scored = scored_rows(trials, model, max_steps, only_swept)
        assert scored.r90_mm is not None  # the model is calibrated (check_sets)
        out[key] = row_radius_coverage(scored, scored.r90_mm)
        if before is not None:
            alone[key] = row_radius_coverage(scored, radii_of_rows(before, scored))
    if before is not None:
        out["covariance_alone"] = alone
    return out


def check_sets(model_path: Path, sets: dict[str, Path], *,
               max_steps: int = DEFAULT_MAX_STEPS) -> dict[str, Any]:
    """Coverage of the calibrated scan intervals on fresh scan campaigns (and, beside it, of
    the covariance alone, calibrated on the same rows, when the calibration tried it)."""
    model = ReadingModel.load(model_path)
    scale = model.r90_scale()
    if scale is None:
        raise ValueError(f"{model_path}: no calibrated scan intervals (run `calibrate` first)")
    before = _covariance_alone(model)
    out: dict[str, Any] = {}
    everything: list[Trial] = []
    for name, path in sets.items():
        trials = scan_trials(path)
        everything.extend(trials)
        ds = load_dataset(path)
        out[name] = {"path": path.name, "trials": len(trials),
                     "twin": _twin_summary(ds.describe()["twin"]),
                     **_set_entry(trials, model, before, max_steps)}
    if len(sets) > 1:
        # The sets together: the mix of shapes the calibration took (its marginal promise).
        out["all sets"] = {"path": None, "trials": len(everything), "twin": None,
                           **_set_entry(everything, model, before, max_steps)}
    import hashlib

    block = model.intervals or {}
    return {"format": REPORT_FORMAT, "level": INTERVAL_LEVEL, "target": list(TARGET_COVERAGE),
            "model_sha256": hashlib.sha256(model_path.read_bytes()).hexdigest(),
            "scale": scale, "radius": block.get("radius"),
            "covariance_alone_scale": None if before is None else before["scale"],
            "calibration": block.get("calibration"),
            "how": "fresh scan campaigns (seeds no model was fitted or calibrated on), each "
                   "trial played through the scan fusion row by row; coverage = share of "
                   "joints within the fusion's own r90 (ScanFusion.r90_mm, what the daemon "
                   "streams: scale × the filter's joint SD × (1 + uneven bend / "
                   "uneven_scale_rad), scale per phase); covariance_alone: scale × the joint "
                   "SD, its scale calibrated on the same calibration rows; 95 % CI: bootstrap "
                   "by trial (2000 replicates); a property of the twin",
            "sets": out}


def markdown(report: dict[str, Any]) -> str:
    """The docs' table (scripts/docs_tables.py)."""
    lines = ["| fresh scan set | rows | coverage, all joints [95 % CI] | "
             "per joint 1…5 (%) [95 % CI] | "
             "median r90 per joint 1…5 (mm) | trials |", "|---|---|---|---|---|---|"]
    for name, entry in report["sets"].items():
        for part, label in (("every_shown_row", "every row shown"),
                            ("after_a_sweep", "after a level's sweep")):
            cov = entry[part]
            t = cov["total"]
            ci = t["ci95"]
            ci_text = f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else ""
            per = " / ".join(percent_cell(j) for j in cov["joints"])
            radii = " / ".join(f"{r:.2f}" for r in cov["radius_mm"])
            lines.append(f"| {name} | {label} | {100 * t['coverage']:.1f} %{ci_text} | {per} | "
                         f"{radii} | {t['n_trials']} |")
    return "\n".join(lines)


def markdown_before_after(report: dict[str, Any]) -> str:
    """The docs' before/after table: the covariance alone against the shipped radii."""
    lines = ["| fresh scan set | rows | covariance alone: coverage [95 % CI] | its median r90 "
             "1…5 (mm) | shipped (uneven bend, phase): coverage [95 % CI] | its median r90 "
             "1…5 (mm) |", "|---|---|---|---|---|---|"]
    for name, entry in report["sets"].items():
        alone = entry.get("covariance_alone")
        if not alone:
            continue
        for part, label in (("every_shown_row", "every row shown"),
                            ("after_a_sweep", "after a level's sweep")):
            cells = []
            for cov in (alone[part], entry[part]):
                t = cov["total"]
                ci = t["ci95"]
                cells.append(f"{100 * t['coverage']:.1f} %" + (
                    f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else ""))
                cells.append(" / ".join(f"{r:.2f}" for r in cov["radius_mm"]))
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)



def named_campaign(item: str) -> tuple[str, Path]:
    """The argparse type of ``--set NAME=CAMPAIGN``."""
    name, sep, path = item.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"--set wants NAME=CAMPAIGN, not {item!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    cal = sub.add_parser("calibrate", help="write the intervals into the reading model")
    cal.add_argument("--model", type=Path, required=True, help="models/scan-fusion.json")
    cal.add_argument("--data", type=Path, action="append", required=True,
                     help="a held-out scan campaign (repeatable)")
    chk = sub.add_parser("check", help="coverage on fresh scan campaigns")
    chk.add_argument("--model", type=Path, required=True)
    chk.add_argument("--set", action="append", required=True, metavar="NAME=CAMPAIGN",
                     type=named_campaign, help="a fresh scan set (repeatable)")
    chk.add_argument("--out", type=Path, required=True, help="the report (JSON)")
    for p in (cal, chk):
        p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                       help="the tendon's full range, steps [1440]")
    args = parser.parse_args(argv)
    try:
        if args.command == "calibrate":
            block = calibrate_reading_model(args.model, args.data, max_steps=args.max_steps)
            rule = block["radius"]
            print(f"scan intervals: scale {rule['scale']} (× the filter's joint SD), after "
                  f"the body is read {rule.get('scale_whole_body')}, uneven_scale_rad "
                  f"{rule.get('uneven_scale_rad')}, on {block['calibration']['trials']} "
                  f"held-out scan trials (the covariance alone: scale {block['scale']})")
            for entry in block["candidates"]:
                print(f"  θ₀ {entry['uneven_scale_rad']}, by phase "
                      f"{'scale_whole_body' in entry}: coverage per calibration campaign "
                      f"(every row, after the body is read) {entry['calibration_coverage']}")
            return 0
        sets = dict(args.set)
        report = check_sets(args.model, sets, max_steps=args.max_steps)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
        print(markdown(report))
    except (OSError, ValueError) as exc:
        print(f"cdmsense scan_intervals: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
