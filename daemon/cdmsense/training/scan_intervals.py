"""The scan joints' 90 % intervals: the filter's covariance, scaled per joint, split-conformal.

**Method.** The scan fusion's Kalman filter (:class:`~cdmsense.shape.fusion.CurvatureFilter`)
keeps a covariance of the notch-wise bend; propagated to the five joints (its linearised map from
the bends to the joints' positions, :meth:`~cdmsense.shape.fusion.CurvatureFilter.joint_sd_mm`)
it gives each joint's SD ``σ_k`` (mm, both axes together), which grows after a bend change
and shrinks as the sweep reads the body again. The filter's noise model is not the twin's
(readings share a trial's offsets, the reading model has bias), so ``σ_k`` alone is not a
calibrated radius: joint k's radius is ``r90_k = c_k · σ_k`` with ``c_k`` the split-conformal
quantile (⌈(n + 1)·0.9⌉-th smallest) of the scores ``error_k / σ_k`` over the rows of held-out
scan trials (whole trials the reading model was not fitted on: the split is by trial). Scored
rows are every row of a scan the daemon would show (the fusion has its sweep's baseline), bent
or straight, mid-sweep or after it: the marginal the dashboard's band needs.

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
from cdmsense.training.dataset import Trial, load_dataset
from cdmsense.training.intervals import TARGET_COVERAGE, conformal_radius, coverage
from cdmsense.training.scan_fusion import ROW_PERIOD_S, swept_rows
from cdmsense.training.stats import ErrorTable, error_table

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
SCAN_INTERVALS_FORMAT = "cdmsense-scan-intervals/1"
REPORT_FORMAT = "cdmsense-scan-intervals-report/1"
DEFAULT_MAX_STEPS = 1440


def fuse_with_sd(trial: Trial, model: ReadingModel, *, max_steps: int = DEFAULT_MAX_STEPS
                 ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Play ``trial`` through the fusion row by row (causal, as ``scan_fusion.fuse_trial``):
    the fused joints ``(rows, 5, 2)``, the filter's joint SDs ``(rows, 5)`` mm, and which rows
    the fusion had a baseline for (the rows the daemon would show)."""
    fusion = ScanFusion(model, max_steps=max_steps)
    steps = trial.signed_steps if trial.signed_steps is not None else np.zeros(trial.rows)
    joints = np.empty((trial.rows, N_JOINTS, 2))
    sd = np.empty((trial.rows, N_JOINTS))
    shown = np.zeros(trial.rows, dtype=bool)
    for i, (rl, rr, el, er) in enumerate(trial.inputs):
        s = int(steps[i])
        shown[i] = fusion.observe(t_s=i * ROW_PERIOD_S, rl=float(rl), rr=float(rr),
                                  el_mm=float(el), er_mm=float(er), ma=max(s, 0), mb=max(-s, 0))
        joints[i] = fusion.joints_mm()
        sd[i] = fusion.filter.joint_sd_mm()
    return joints, sd, shown


def _scan_trials(path: Path) -> list[Trial]:
    trials = [t for t in load_dataset(path).trials if t.pattern in (None, "scan")]
    if not trials:
        raise ValueError(f"{path}: no scan trials (record with --pattern scan)")
    return trials


def _errors(trials: Sequence[Trial], model: ReadingModel, max_steps: int,
            only_swept: bool = False) -> tuple[ErrorTable, FloatArray]:
    """Per shown row: the fused joints' errors (an ErrorTable) and the filter's SDs."""
    truth: list[FloatArray] = []
    pred: list[FloatArray] = []
    sds: list[FloatArray] = []
    rows: list[int] = []
    for t in trials:
        joints, sd, shown = fuse_with_sd(t, model, max_steps=max_steps)
        keep = shown & swept_rows(t) if only_swept else shown
        truth.append(t.joints_mm[keep].reshape(-1, 2 * N_JOINTS))
        pred.append(joints[keep].reshape(-1, 2 * N_JOINTS))
        sds.append(sd[keep])
        rows.append(int(keep.sum()))
    y = np.concatenate(truth)
    ok = np.all(np.isfinite(y), axis=1)
    errors = error_table([t.name for t in trials], [t.section for t in trials], rows,
                         ["bend"] * sum(rows), np.where(ok[:, None], y, np.nan),
                         np.concatenate(pred), True)
    return errors, np.concatenate(sds)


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
    sources = []
    for path in calibration:
        ds = load_dataset(path)
        if ds.content_sha256 in fitted:
            raise ValueError(f"{path}: the reading model was fitted on it; calibrate on "
                             f"held-out scan trials")
        found = _scan_trials(path)
        trials.extend(found)
        sources.append({"path": path.name, "content_sha256": ds.content_sha256,
                        "trials": len(found), "twin": _twin_summary(ds.describe()["twin"])})
    errors, sd = _errors(trials, model, max_steps)
    scale = joint_scales(errors.errors, sd)
    if any(s is None for s in scale):
        raise ValueError("too few calibration rows with ground truth for every joint")
    block: dict[str, Any] = {
        "format": SCAN_INTERVALS_FORMAT, "level": INTERVAL_LEVEL, "scale": scale,
        "method": "r90_k = scale_k × the filter's SD of joint k (its notch covariance "
                  "propagated to the joint); scale_k = the ⌈(n+1)·level⌉-th smallest of the n "
                  "scores error_k / SD_k of every shown row of held-out scan trials",
        "calibration": {"datasets": sources, "trials": len(trials),
                        "rows": int(np.isfinite(errors.errors[:, 0]).sum())},
    }
    data = json.loads(model_path.read_text())
    data["intervals"] = block
    model_path.write_text(json.dumps(data, indent=2) + "\n")
    return block


def _coverage(trials: Sequence[Trial], model: ReadingModel, scale: Sequence[float],
              max_steps: int, only_swept: bool) -> dict[str, Any]:
    errors, sd = _errors(trials, model, max_steps, only_swept)
    r90 = sd * np.asarray(scale)[None, :]
    # Row-wise radii: each error relative to its own row's radius, against a radius of 1.
    out = coverage(dataclasses.replace(errors, errors=errors.errors / r90), [1.0] * N_JOINTS)
    out["radius_mm"] = [round(float(np.median(r90[:, k])), 4) for k in range(N_JOINTS)]
    out["radius_note"] = "median r90 per joint over the scored rows (it varies row by row)"
    return out


def check_sets(model_path: Path, sets: dict[str, Path], *,
               max_steps: int = DEFAULT_MAX_STEPS) -> dict[str, Any]:
    """Coverage of the calibrated scan intervals on fresh scan campaigns."""
    model = ReadingModel.load(model_path)
    scale = model.r90_scale()
    if scale is None:
        raise ValueError(f"{model_path}: no calibrated scan intervals (run `calibrate` first)")
    out: dict[str, Any] = {}
    everything: list[Trial] = []
    for name, path in sets.items():
        trials = _scan_trials(path)
        everything.extend(trials)
        ds = load_dataset(path)
        out[name] = {"path": path.name, "trials": len(trials),
                     "twin": _twin_summary(ds.describe()["twin"]),
                     "every_shown_row": _coverage(trials, model, scale, max_steps, False),
                     "after_a_sweep": _coverage(trials, model, scale, max_steps, True)}
    if len(sets) > 1:
        # The sets together: the mix of shapes the calibration took (its marginal promise).
        out["all sets"] = {"path": None, "trials": len(everything), "twin": None,
                           "every_shown_row": _coverage(everything, model, scale, max_steps,
                                                        False),
                           "after_a_sweep": _coverage(everything, model, scale, max_steps,
                                                      True)}
    import hashlib

    return {"format": REPORT_FORMAT, "level": INTERVAL_LEVEL, "target": list(TARGET_COVERAGE),
            "model_sha256": hashlib.sha256(model_path.read_bytes()).hexdigest(),
            "scale": scale, "calibration": (model.intervals or {}).get("calibration"),
            "how": "fresh scan campaigns (seeds no model was fitted or calibrated on), each "
                   "trial played through the scan fusion row by row; coverage = share of "
                   "joints within r90 = scale × the filter's joint SD of the fused joint, "
                   "95 % CI: bootstrap by trial (2000 replicates); a property of the twin",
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
            per = " / ".join(_percent(j) for j in cov["joints"])
            radii = " / ".join(f"{r:.2f}" for r in cov["radius_mm"])
            lines.append(f"| {name} | {label} | {100 * t['coverage']:.1f} %{ci_text} | {per} | "
                         f"{radii} | {t['n_trials']} |")
    return "\n".join(lines)


def _percent(part: dict[str, Any]) -> str:
    if part["coverage"] is None:
        return "–"
    ci = part["ci95"]
    return f"{100 * part['coverage']:.0f}" + (f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"
                                              if ci else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    cal = sub.add_parser("calibrate", help="write the intervals into the reading model")
    cal.add_argument("--model", type=Path, required=True, help="models/scan-fusion.json")
    cal.add_argument("--data", type=Path, action="append", required=True,
                     help="a held-out scan campaign (repeatable)")
    chk = sub.add_parser("check", help="coverage on fresh scan campaigns")
    chk.add_argument("--model", type=Path, required=True)
    chk.add_argument("--set", action="append", required=True, metavar="NAME=CAMPAIGN")
    chk.add_argument("--out", type=Path, required=True, help="the report (JSON)")
    for p in (cal, chk):
        p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                       help="the tendon's full range, steps [1440]")
    args = parser.parse_args(argv)
    try:
        if args.command == "calibrate":
            block = calibrate_reading_model(args.model, args.data, max_steps=args.max_steps)
            print(f"scan intervals: scale {block['scale']} (× the filter's joint SD) on "
                  f"{block['calibration']['trials']} held-out scan trials")
            return 0
        sets: dict[str, Path] = {}
        for item in args.set:
            name, sep, path = item.partition("=")
            if not sep or not name or not path:
                parser.error(f"--set wants NAME=CAMPAIGN, not {item!r}")
            sets[name] = Path(path)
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
