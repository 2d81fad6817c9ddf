"""90 % intervals that follow the trial: a full-shape network's, scaled by its partner's distance.

**Why.** The fixed radii (:mod:`~cdmsense.training.intervals`) are one circle per joint. The full
and depth models' error differs more between trials than between rows (a trial's mean error
spreads 0.5–2.7 mm on one campaign), so one campaign's coverage moves with how hard its trials
happened to be: the full model covered 97.0 % of the blind uniform campaign (seed 77) and 81.6 %
of another (the trial runner's, seed 48213) with the same radii; no fixed radius holds 85–95 %
on both. A trial that is hard for one network is one whose readings are unlike their training
(a placement, friction or slack the campaign rarely drew), and two networks trained apart
(the full model on the section campaign, the depth model on the uniform one with the depth
as an input) then disagree: their per-trial mean disagreement correlates 0.80–0.94 with the
full model's per-trial mean error on every fresh campaign. That is the signal of a deep
ensemble, with two members the daemon already ships.

**Method** (locally adaptive split-conformal). For a row and joint k, ``d_k`` is the distance (mm)
between the model's estimate and its partner's on the same reading, and the score is
``error_k / (floor_k + d_k)`` with ``floor_k = FLOOR_SHARE · scale_k`` (a tenth of the joint's
mean training error, so a radius never collapses where the two happen to agree). On every
trial of a calibration campaign neither network trained or validated on (make model's
single-sample uniform-depth campaign, seed 6, as the stream reads), ``q_k`` is the
⌈(n + 1)·0.9⌉-th smallest of joint k's scores (every calibration trial scores every joint of a
full-shape model, so no pooling over joints is needed) and the radius of a new row is
``r_k = q_k · (floor_k + d_k)`` (:class:`cdmsense.estimator.intervals.PartnerRadii`). The
daemon computes it per estimate (one more ONNX call, timed with the estimate); without the
partner file it falls back to the fixed radii.

``python -m cdmsense.training.partner_intervals calibrate --model models/full.onnx --partner
models/depth.onnx --calibration CAMPAIGN`` writes the rule into the model's sidecar (``make
model`` does it for both); ``check --model M ... --set NAME=CAMPAIGN ... --out REPORT`` scores
every set with the partner radii beside the fixed ones (scripts/partner_intervals.sh).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.intervals import (
    INTERVAL_LEVEL,
    N_JOINTS,
    PARTNER_KIND,
    PartnerRadii,
    partner_of,
    radii_of,
)
from cdmsense.estimator.model import OnnxModel
from cdmsense.estimator.sidecar import ModelError
from cdmsense.training.calibration_campaign import require_unseen
from cdmsense.training.dataset import Dataset, Trial, inputs_of, load_dataset
from cdmsense.training.intervals import (
    TARGET_COVERAGE,
    calibrated_digests,
    conformal_radius,
    coverage,
    model_errors,
    write_intervals,
)
from cdmsense.training.scan_intervals import named_campaign

FloatArray = npt.NDArray[np.float64]
FLOOR_SHARE = 0.1  # floor_k = FLOOR_SHARE x the joint's mean training error (scale_mm)
# The floors the check also calibrates and scores (the choice's neighbours; 0 = no floor).
FLOOR_ALTERNATIVES: tuple[float, ...] = (0.0, 0.1, 0.25, 0.5, 1.0)


def partner_distances(model: OnnxModel, partner: OnnxModel,
                      trials: Sequence[Trial]) -> FloatArray:
    """``(rows, 5)``: per row (trials stacked in order, as :func:`model_errors` stacks them)
    and joint, the distance (mm) between the two full-shape models' estimates."""
    x = inputs_of(trials)
    a = model.predict(x).reshape(-1, N_JOINTS, 2)
    b = partner.predict(x).reshape(-1, N_JOINTS, 2)
    return np.asarray(np.linalg.norm(a - b, axis=2), dtype=np.float64)


def _scales(model: OnnxModel) -> FloatArray:
    block = model.sidecar.raw.get("intervals") or {}
    scale = block.get("scale_mm")
    if not isinstance(scale, list) or len(scale) != N_JOINTS or any(s is None for s in scale):
        raise ValueError(f"{model.name}: its sidecar has no per-joint scale (intervals.scale_mm "
                         "of all five joints); calibrate its fixed radii first")
    return np.asarray(scale, dtype=np.float64)


def _full_shape(path: Path) -> OnnxModel:
    model = OnnxModel(path)
    if not model.sidecar.all_joints:
        raise ValueError(f"{path}: not a full-shape model (it estimates one joint)")
    return model


def partner_quantile(errors: FloatArray, distances: FloatArray, floor: FloatArray,
                     level: float = INTERVAL_LEVEL, *, pooled: bool = False) -> FloatArray:
    """Per joint, the split-conformal quantile of the scores ``error / (floor + distance)``
    (``pooled``: one quantile of every joint's scores, repeated; the first rule tried)."""
    scores = errors / (floor[None, :] + distances)
    columns = [scores.reshape(-1)] * N_JOINTS if pooled else [scores[:, k]
                                                              for k in range(N_JOINTS)]
    out = []
    for col in columns:
        q = conformal_radius(col, level)
        if q is None:
            raise ValueError("no finite calibration scores")
        out.append(q)
    return np.asarray(out, dtype=np.float64)


def calibrate_partner(onnx_path: Path, partner_path: Path, calibration: Dataset,
                      floor_share: float = FLOOR_SHARE,
                      level: float = INTERVAL_LEVEL) -> dict[str, Any]:
    """Write the partner rule into ``onnx_path``'s sidecar (its fixed radii kept as the
    fallback), calibrated on every trial of ``calibration``; returns the rule's block."""
    model, partner = _full_shape(onnx_path), _full_shape(partner_path)
    for m in (model, partner):
        require_unseen(m, calibration)
    floor = floor_share * _scales(model)
    trials = list(calibration.trials)
    errors = model_errors(model, trials).errors
    q = partner_quantile(errors, partner_distances(model, partner, trials), floor, level)
    spec = ((calibration.manifest or {}).get("campaign") or {}).get("spec") or {}
    rule = {
        "kind": PARTNER_KIND, "model": partner.name,
        "onnx_sha256": partner.sidecar.raw.get("onnx_sha256"),
        "quantile": [round(float(v), 5) for v in q],
        "floor_mm": [round(float(f), 5) for f in floor], "floor_share": floor_share,
        "method": "locally adaptive split-conformal per joint: score = joint error / (floor "
                  "+ the distance to the partner's estimate of that joint); r90_k = the "
                  "⌈(n+1)·level⌉-th smallest of joint k's n scores × (floor_k + distance)",
        "calibration": {"trials": [t.name for t in trials],
                        "digests": [t.digest for t in trials],
                        "campaign": {"path": Path(calibration.path).name, "trials": len(trials),
                                     "content_sha256": calibration.content_sha256,
                                     "samples_per_step": spec.get("samples_per_step"),
                                     "depths": spec.get("depths")}},
    }
    block = dict(model.sidecar.raw.get("intervals") or {})
    block["partner"] = rule
    write_intervals(onnx_path, block)
    return rule


def radius_table(rule: PartnerRadii, distances: FloatArray) -> FloatArray:
    """Each row's radii (mm) under ``rule``, ``(rows, 5)`` (the daemon's formula, vectorised)."""
    return np.asarray(rule.quantile)[None, :] * (np.asarray(rule.floor_mm)[None, :] + distances)


def partner_radii(model: OnnxModel, trials: Sequence[Trial]) -> FloatArray | None:
    """The rows' radii under the model's partner rule, as the daemon computes them, when it has
    one and its partner (the same file, by sha256) lies beside it; else None."""
    rule = partner_of(model.sidecar.raw, model.name)
    if rule is None or not model.sidecar.all_joints:
        return None
    path = model.path.with_name(f"{rule.model}.onnx")
    if not path.is_file():
        return None
    partner = OnnxModel(path)
    if partner.sidecar.raw.get("onnx_sha256") != rule.onnx_sha256 or not partner.sidecar.all_joints:
        return None
    return radius_table(rule, partner_distances(model, partner, trials))


def partner_coverage(model: OnnxModel, partner: OnnxModel,
                     trials: Sequence[Trial]) -> dict[str, Any]:
    """On ``trials`` minus every trial that calibrated either rule: coverage with the partner
    radii and with the fixed ones, and the rows' median radii."""
    rule = partner_of(model.sidecar.raw, model.name)
    fixed = radii_of(model.sidecar.raw, model.name)
    if rule is None or fixed is None:
        raise ValueError(f"{model.name}: no partner rule (calibrate it first)")
    if rule.onnx_sha256 != partner.sidecar.raw.get("onnx_sha256"):
        raise ValueError(f"{model.name}'s rule was calibrated against another {rule.model} "
                         "(sha256)")
    used = calibrated_digests(model)
    scored = [t for t in trials if t.digest not in used]
    if not scored:
        raise ValueError("every trial here calibrated the intervals: nothing to score")
    errors = model_errors(model, scored)
    distances = partner_distances(model, partner, scored)
    table = radius_table(rule, distances)
    # How well the distance tells a hard trial: per trial, mean error against mean distance.
    per_trial = np.array([[np.nanmean(errors.errors[errors.trial == i]),
                           np.nanmean(distances[errors.trial == i])]
                          for i in np.unique(errors.trial)])
    r = float(np.corrcoef(per_trial.T)[0, 1]) if len(per_trial) > 2 else None
    return {"partner": coverage(errors, table), "fixed": coverage(errors, fixed),
            "trials": len(scored), "trial_error_distance_r": r}


def floor_alternatives(model: OnnxModel, partner: OnnxModel, calibration: Dataset,
                       sets: Sequence[tuple[str, Dataset]],
                       floors: Sequence[float] = FLOOR_ALTERNATIVES) -> list[dict[str, Any]]:
    """Each floor share calibrated on ``calibration`` (per joint, and the shipped floor with
    one pooled quantile too) and its pooled coverage and lowest joint's on every set: the
    choice among its neighbours, one figure each."""
    scale = _scales(model)
    cal = list(calibration.trials)
    e_cal = model_errors(model, cal).errors
    d_cal = partner_distances(model, partner, cal)
    per_set = [(name, model_errors(model, list(d.trials)).errors,
                partner_distances(model, partner, list(d.trials))) for name, d in sets]
    rules = [(share, False) for share in floors] + [(FLOOR_SHARE, True)]
    out = []
    for share, pooled in rules:
        floor = share * scale
        q = partner_quantile(e_cal, d_cal, floor, pooled=pooled)
        cov: dict[str, dict[str, float]] = {}
        for name, e, d in per_set:
            inside = np.where(np.isfinite(e), e <= q[None, :] * (floor[None, :] + d), np.nan)
            cov[name] = {"all": float(np.nanmean(inside)),
                         "lowest_joint": float(np.nanmin(np.nanmean(inside, axis=0)))}
        out.append({"floor_share": share, "quantile": "pooled" if pooled else "per joint",
                    "quantiles": [round(float(v), 4) for v in q], "coverage": cov})
    return out


def check(models: Sequence[Path], sets: Sequence[tuple[str, Path]],
          calibration: Path | None = None) -> dict[str, Any]:
    """The report of ``check``: every model with a partner rule on every set."""
    loaded = [(name, load_dataset(path)) for name, path in sets]
    rows = []
    for path in models:
        model = _full_shape(path)
        rule = partner_of(model.sidecar.raw, model.name)
        if rule is None:
            raise ValueError(f"{path}: no partner rule in its sidecar")
        partner = _full_shape(path.with_name(f"{rule.model}.onnx"))
        row: dict[str, Any] = {
            "model": model.name, "partner": rule.model, "quantile": rule.quantile,
            "floor_mm": list(rule.floor_mm),
            "calibration": model.sidecar.raw["intervals"]["partner"]["calibration"]["campaign"],
            "sets": [{"set": name, **partner_coverage(model, partner, d.trials)}
                     for name, d in loaded]}
        if calibration is not None:
            row["floors"] = floor_alternatives(model, partner, load_dataset(calibration), loaded)
        rows.append(row)
    return {"format": "cdmsense-partner-coverage/1", "level": INTERVAL_LEVEL,
            "target": list(TARGET_COVERAGE),
            "how": "each set's trials none of the models trained, validated or was calibrated "
                   "on; coverage = share of joints within r90 of their estimate, with the "
                   "partner radii (per row) and with the fixed radii (per joint), 95 % CI: "
                   "bootstrap by trial within sections (2000 replicates)",
            "sets": [{"set": name, "path": str(path), "trials": len(d.trials),
                      "content_sha256": d.content_sha256}
                     for (name, path), (_, d) in zip(sets, loaded, strict=True)],
            "models": rows}


def _pct(part: dict[str, Any]) -> str:
    ci = part["ci95"]
    return f"{100 * part['coverage']:.1f} % [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def markdown(report: dict[str, Any]) -> str:
    """Coverage per model and set, partner radii beside fixed ones (docs/training.md)."""
    lo, hi = report["target"]
    lines = ["| model (partner) | fresh set | trials | trials' error ~ distance (r) | fixed radii: "
             "coverage | partner radii: coverage | partner r90 per joint 1…5, median (mm) | "
             "85–95 %: fixed / partner |",
             "|---|---|---|---|---|---|---|---|"]
    for row in report["models"]:
        for s in row["sets"]:
            fixed, part = s["fixed"]["total"], s["partner"]["total"]
            radii = " / ".join(f"{r:.2f}" for r in s["partner"]["radius_mm"])
            verdict = " / ".join("yes" if lo <= p["coverage"] <= hi else "**no**"
                                 for p in (fixed, part))
            r = s.get("trial_error_distance_r")
            lines.append(f"| {row['model']} ({row['partner']}) | {s['set']} | {s['trials']} | "
                         f"{'–' if r is None else f'{r:.2f}'} | {_pct(fixed)} | {_pct(part)} | "
                         f"{radii} | {verdict} |")
    return "\n".join(lines)


def floors_markdown(report: dict[str, Any]) -> str:
    """Coverage of each rule (calibrated on the same campaign) on every set: all joints, and
    in brackets the lowest joint's."""
    names = [s["set"] for s in report["sets"]]
    lines = ["| model | floor share | quantile | " + " | ".join(names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for row in report["models"]:
        for alt in row.get("floors") or []:
            cells = " | ".join(f"{100 * alt['coverage'][n]['all']:.1f} % "
                               f"({100 * alt['coverage'][n]['lowest_joint']:.0f})"
                               for n in names)
            lines.append(f"| {row['model']} | {alt['floor_share']:g} | {alt['quantile']} | "
                         f"{cells} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="90 % intervals of a full-shape model scaled by a partner model's "
                    "disagreement: calibrate them, or check them on fresh campaigns")
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("calibrate", help="write the partner rule into the model's sidecar")
    c.add_argument("--model", type=Path, required=True, help="the full-shape model (.onnx)")
    c.add_argument("--partner", type=Path, required=True,
                   help="the other full-shape model whose disagreement scales the radii")
    c.add_argument("--calibration", type=Path, required=True,
                   help="a campaign neither trained or validated on, recorded as the stream "
                        "reads (sim-dataset --samples-per-step 1)")
    c.add_argument("--floor-share", type=float, default=FLOOR_SHARE,
                   help=f"the floor, times the joint's mean training error [{FLOOR_SHARE}]")
    k = sub.add_parser("check", help="coverage on fresh campaigns (never calibrates)")
    k.add_argument("--model", type=Path, action="append", required=True,
                   help="a model with a partner rule (repeatable; its partner beside it)")
    k.add_argument("--set", type=named_campaign, action="append", required=True,
                   metavar="NAME=CAMPAIGN", help="a fresh campaign (repeatable)")
    k.add_argument("--calibration", type=Path,
                   help="the calibration campaign: also score the floor alternatives")
    k.add_argument("--out", type=Path, default=Path("docs/data/intervals-partner.json"),
                   help="the report (and a .md beside it) [docs/data/intervals-partner.json]")
    args = parser.parse_args(argv)
    try:
        if args.command == "calibrate":
            if args.floor_share < 0:
                parser.error("--floor-share is at least 0")
            rule = calibrate_partner(args.model, args.partner, load_dataset(args.calibration),
                                     args.floor_share)
            print(f"{args.model.name}: r90 = {rule['quantile']} x (floor {rule['floor_mm']} mm "
                  f"+ distance to {rule['model']}) on {rule['calibration']['campaign']['trials']}"
                  " calibration trials")
        else:
            report = check(args.model, args.set, args.calibration)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
            text = markdown(report) + "\n\n" + floors_markdown(report)
            args.out.with_suffix(".md").write_text(
                "# Partner intervals: coverage of the 90 % joint intervals\n\n"
                + report["how"] + ".\n\n" + text + "\n")
            print(text)
    except (OSError, ValueError, ModelError) as exc:
        print(f"cdmsense partner intervals: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
