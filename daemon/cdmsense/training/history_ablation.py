"""Where history helps: the TCN against the stateless network on input subsets (issue 15, item 2).

On the daemon's four readings the history model (:mod:`~cdmsense.training.history_tcn`) ties
the stateless network of the same size (docs/training.md, "History-aware"). The hypothesis this
module tests: on the twin the flex sensors and the encoders respond to the bend with different
hysteresis, so the stateless network reads the branch (bending or straightening) from how the
instantaneous readings relate, and history can only help where the inputs cannot tell the
branch. So, per input subset (:data:`SUBSETS`; the columns are chosen by
:func:`cdmsense.training.ablation.features`, the same as the stateless input ablation's):

* ``rfs``: R_L, R_R and the section's nominal depth (no encoder; the daemon knows the section);
* ``encoders``: E_L, E_R (no flex sensor);
* ``all``: the four readings (the shipped model's inputs, retrained here at this budget);
* ``rfs_no_depth``: R_L, R_R alone (not even the section);

the stateless network (:func:`~cdmsense.training.history_eval.train_stateless`) and the TCN
(:func:`~cdmsense.training.history_tcn.fit_tcn`) are trained with the same recipe and budget
(the history model's config, the same epochs, batch, rate, input noise, best validation epoch
kept), on the same campaign, split and training seeds; only the inputs differ between subsets,
only the window between the two arms. Both are scored on every trial of a fresh campaign (none
seen in training), each row's error averaged over the training seeds, per row class
(:data:`~cdmsense.training.history_eval.CLASSES`) with the paired change TCN vs stateless and its
95 % interval by trial bootstrap (:func:`~cdmsense.training.history_eval.class_summary`, the
existing report's statistics), and each seed's own change beside it.

``python -m cdmsense.training.history_ablation --train-data MIXED --fresh FRESH
--out docs/data/history-ablation.json`` (``scripts/evaluate_history_ablation.sh`` builds the
campaigns). The report is rewritten after every subset, so a cut-off run keeps what it finished.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.training import ablation
from cdmsense.training.dataset import Trial, load_dataset, split_by_trial, targets_of
from cdmsense.training.history_cli import add_campaigns, add_quiet, torch_missing
from cdmsense.training.history_eval import CLASSES, TARGET_REDUCTION, class_summary, row_classes
from cdmsense.training.train import TrainConfig

FloatArray = npt.NDArray[np.float64]
TrialColumns = Callable[[Trial], FloatArray]

# name -> (the stateless ablation's subset it takes its columns from, what it keeps).
# The decisive case first: a cut-off run has it.
SUBSETS: dict[str, tuple[str, str]] = {
    "rfs": ("rfs_section", "R_L, R_R and the section's nominal depth (no encoder)"),
    "encoders": ("encoders", "E_L, E_R (no flex sensor)"),
    "all": ("all", "R_L, R_R, E_L, E_R (the daemon's inputs, as shipped)"),
    # the flex sensors alone, not even told the section: the depth must come from the readings
    "rfs_no_depth": ("", "R_L, R_R alone (no encoder, no section)"),
}
COLUMNS: dict[str, tuple[str, ...]] = {
    "rfs": ("R_L", "R_R", "section depth (mm)"),
    "encoders": ("E_L", "E_R"),
    "all": ("R_L", "R_R", "E_L", "E_R"),
    "rfs_no_depth": ("R_L", "R_R"),
}
DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2)
ARMS = ("stateless", "history")  # class_summary's names: "history" is the TCN


def columns(subset: str) -> TrialColumns:
    """A trial's rows -> the subset's columns ``(n, k)``, in :data:`COLUMNS` order."""
    if subset not in SUBSETS:
        raise ValueError(f"unknown input subset {subset!r}: {', '.join(SUBSETS)}")
    source = SUBSETS[subset][0]

    def pick(t: Trial) -> FloatArray:
        if not source:  # not one of the stateless ablation's subsets
            return np.asarray(t.inputs[:, :2], dtype=np.float64)
        return ablation.features(t.inputs, np.full(t.rows, t.section, dtype=np.int64), source)

    return pick


def train_pair(train: list[Trial], validation: list[Trial], config: TrainConfig, subset: str,
               *, epochs: int) -> tuple[dict[str, Callable[[Trial], FloatArray]], dict[str, Any]]:
    """The stateless network and the TCN on one subset, the same recipe and ``epochs``."""
    from cdmsense.training.history_eval import train_stateless
    from cdmsense.training.history_tcn import fit_tcn, tcn_predict
    from cdmsense.training.network import CalibrationNet, parameter_count

    cols = columns(subset)
    cfg = replace(config, epochs=epochs)
    n_in = cols(train[0]).shape[1]
    t0 = time.perf_counter()
    fit_info: dict[str, Any] = {}
    stateless = train_stateless(train, validation, cfg, features=cols, info=fit_info)
    t1 = time.perf_counter()
    tcn = fit_tcn(train, validation, cfg, epochs=epochs, features=cols)
    info = {"stateless_seconds": round(t1 - t0, 1), "tcn_seconds": tcn.seconds,
            "stateless_epochs_run": fit_info["epochs_run"],
            "stateless_best_epoch": fit_info["best_epoch"], "tcn_epochs_run": epochs,
            "tcn_best_epoch": tcn.best_epoch, "tcn_parameters": tcn.parameters,
            # the network train_stateless builds (train.build_module) on these columns
            "stateless_parameters": parameter_count(
                CalibrationNet(2, cfg.resolved_width, inputs=n_in))}
    return {"stateless": stateless, "history": tcn_predict(tcn)}, info


def row_errors(trials: Sequence[Trial], predict: Callable[[Trial], FloatArray]
               ) -> list[FloatArray]:
    """Each trial's per-row Euclidean error of the section's joint, mm."""
    return [np.linalg.norm(predict(t) - targets_of([t], "fast"), axis=1) for t in trials]


def summarise(errors_by_seed: dict[int, dict[str, list[FloatArray]]], trials: Sequence[Trial]
              ) -> dict[str, Any]:
    """Per row class: both arms' error averaged over the seeds (row by row) with intervals and
    the paired change, and each seed's own paired change."""
    seeds = sorted(errors_by_seed)
    masks = [row_classes(t) for t in trials]
    sections = [t.section for t in trials]
    mean_errors = {arm: [np.mean([errors_by_seed[s][arm][i] for s in seeds], axis=0)
                         for i in range(len(trials))] for arm in ARMS}
    out: dict[str, Any] = {}
    for cls in CLASSES:
        cls_masks = [m[cls] for m in masks]
        s = class_summary(mean_errors, cls_masks, sections)
        if s.get("n_rows"):
            s["per_seed"] = {
                str(seed): class_summary(errors_by_seed[seed], cls_masks, sections)[
                    "reduction_vs_stateless"] for seed in seeds}
        out[cls] = s
    return out


def evaluate(train_data: Path, fresh_data: Path, *, subsets: Sequence[str] = tuple(SUBSETS),
             seeds: Sequence[int] = DEFAULT_SEEDS, epochs: int | None = None,
             split_seed: int = 0, shipped_sidecar: Path | None = None,
             out: Path | None = None, progress: bool = True,
             config: TrainConfig | None = None) -> dict[str, Any]:
    """Train both arms per subset and seed, score the fresh trials, summarise (``config``:
    another recipe than the history model's, for tests; its epochs are ``epochs``')."""
    import torch

    from cdmsense.training.history import HISTORY_CONFIG
    from cdmsense.training.history_tcn import CHANNELS, DILATIONS, TCN_EPOCHS, WINDOW

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    budget = epochs or TCN_EPOCHS

    def say(msg: str) -> None:
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    for s in subsets:
        columns(s)  # unknown names fail before any training
    data = load_dataset(train_data)
    base = replace(config or HISTORY_CONFIG, seed=split_seed)
    split = split_by_trial(data.trials, split_seed,
                           validation_fraction=base.validation_fraction,
                           test_fraction=base.test_fraction)
    tr, va = data.subset(split.train), data.subset(split.validation)
    shipped_split: bool | None = None
    if shipped_sidecar is not None and shipped_sidecar.is_file():
        sc = json.loads(shipped_sidecar.read_text())
        shipped_split = (sc.get("dataset", {}).get("content_sha256") == data.content_sha256
                         and sc.get("split") == split.as_dict())
    fresh = load_dataset(fresh_data)
    trials = list(fresh.trials)
    report: dict[str, Any] = {
        "train_data": {"path": str(train_data), "content_sha256": data.content_sha256,
                       "trials": len(data.trials), "split": split.as_dict(),
                       "same_split_as_shipped_history": shipped_split},
        "fresh": {"path": str(fresh_data), "content_sha256": fresh.content_sha256,
                  "trials": len(trials), "rows": sum(t.rows for t in trials),
                  "patterns": sorted({t.pattern or "?" for t in trials})},
        "twin_figures": "every error here is a property of the digital twin (its friction "
                        "hysteresis, sensor and rack models), not of a rig",
        "budget": {"epochs_each_arm": budget, "training_seeds": list(seeds),
                   "split_seed": split_seed, "batch_size": base.batch_size, "lr": base.lr,
                   "input_noise": base.input_noise, "width": base.resolved_width,
                   "threads": 1,
                   "recipe": "the history model's config (training/history.py HISTORY_CONFIG) "
                             "for both arms: Adam, one-cycle rate, the same epochs, the best "
                             "validation epoch kept; the stateless arm's early stopping "
                             f"(patience {base.patience} after the rate's peak) as in "
                             "train.fit_network"},
        "arms": {"stateless": "the width-128 fast-size network on the subset's columns of the "
                              "current row (history_eval.train_stateless)",
                 "history": f"causal TCN (kernel 2, dilations {', '.join(map(str, DILATIONS))}"
                            f": {WINDOW} rows; {CHANNELS} channels) on the subset's columns + "
                            "the same width-128 network (history_tcn.fit_tcn)"},
        "classes": list(CLASSES),
        "error": "mean Euclidean error of the joint at the sensors' section (mm), each row's "
                 "error averaged over the training seeds; 95 % intervals by trial bootstrap",
        "subsets": {},
    }
    for subset in subsets:
        by_seed: dict[int, dict[str, list[FloatArray]]] = {}
        runs: dict[str, Any] = {}
        for seed in seeds:
            say(f"{subset}: training seed {seed} (both arms, {budget} epochs each)")
            predictors, info = train_pair(tr, va, replace(base, seed=seed), subset,
                                          epochs=budget)
            by_seed[seed] = {arm: row_errors(trials, predictors[arm]) for arm in ARMS}
            runs[str(seed)] = info
        by_class = summarise(by_seed, trials)
        straight = by_class["straighten"]["reduction_vs_stateless"]
        report["subsets"][subset] = {
            "inputs": SUBSETS[subset][1], "columns": list(COLUMNS[subset]),
            "runs": runs, "by_class": by_class,
            "target": {"straighten_reduction": TARGET_REDUCTION, "value": straight["value"],
                       "ci95": straight["ci95"],
                       "met": straight["value"] >= TARGET_REDUCTION,
                       "met_by_interval": straight["ci95"][0] >= TARGET_REDUCTION}}
        report["seconds"] = round(time.perf_counter() - t0, 1)
        if out is not None:
            write_report(report, out)
        say(f"{subset}: TCN vs stateless on straightening rows {_pct(straight['value'])} %")
    return report


def write_report(report: dict[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(out)


def _pct(reduction: float) -> str:
    """A reduction as a signed change in %, negative = lower error (no "-0.0")."""
    return f"{-100 * reduction + 0.0:+.1f}"


def _change(r: dict[str, Any]) -> str:
    """A paired reduction as the docs write it: negative = the TCN's error is lower."""
    return f"{_pct(r['value'])} % [{_pct(r['ci95'][1])}, {_pct(r['ci95'][0])}]"


def _mm(p: dict[str, Any]) -> str:
    return f"{p['mean_mm']:.3f} [{p['ci95_mm'][0]:.3f}, {p['ci95_mm'][1]:.3f}]"


def markdown(report: dict[str, Any]) -> str:
    """Per subset and row class: both arms' error, the paired change, each seed's change."""
    seeds = report["budget"]["training_seeds"]
    lines = ["| inputs | rows | trials | stateless (mm) | TCN (mm) | TCN vs stateless | "
             f"per training seed ({', '.join(map(str, seeds))}) |",
             "|---|---|---|---|---|---|---|"]
    for subset, s in report["subsets"].items():
        for cls, c in s["by_class"].items():
            if not c.get("n_rows"):
                continue
            p = c["predictors"]
            per_seed = " / ".join(_pct(c["per_seed"][str(k)]["value"]) for k in seeds)
            lines.append(f"| {subset}: {', '.join(s['columns'])} | {cls} ({c['n_rows']}) | "
                         f"{c['n_trials']} | {_mm(p['stateless'])} | {_mm(p['history'])} | "
                         f"{_change(c['reduction_vs_stateless'])} | {per_seed} % |")
    return "\n".join(lines)


def targets_markdown(report: dict[str, Any]) -> str:
    """Issue 15's target (≥ 25 % lower error on straightening rows), per subset, and the
    stateless network's own straightening-vs-bending gap (what the inputs tell of the branch)."""
    lines = ["| inputs | stateless: straightening / bending rows (mm) | TCN vs stateless on "
             "straightening rows | on every row | target ≥ 25 % lower: met |",
             "|---|---|---|---|---|"]
    for subset, s in report["subsets"].items():
        st = s["by_class"]["straighten"]["predictors"]["stateless"]["mean_mm"]
        be = s["by_class"]["bend"]["predictors"]["stateless"]["mean_mm"]
        t = s["target"]
        verdict = ("yes" if t["met_by_interval"] else "by the mean only") if t["met"] else "**no**"
        every = _change(s["by_class"]["all"]["reduction_vs_stateless"])
        lines.append(f"| {subset}: {', '.join(s['columns'])} | {st:.3f} / {be:.3f} | "
                     f"{_change(t)} | {every} | {verdict} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Where history helps: the TCN against the stateless network of the same "
                    "size and budget on input subsets (RFS and the section, encoders only, "
                    "all four, RFS alone), scored on a fresh campaign per row class (mm).")
    add_campaigns(parser,
                  train_help="the mixed campaign the history model trains on (make model's)",
                  fresh_help="a fresh mixed-pattern campaign (another seed; none of it trained)")
    parser.add_argument("--subsets", default=",".join(SUBSETS),
                        help=f"comma-separated, in order [{','.join(SUBSETS)}]")
    parser.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)),
                        help="training seeds, both arms each [%(default)s]")
    parser.add_argument("--epochs", type=int, default=None,
                        help="epochs for each arm [the TCN's make-model budget, 24]")
    parser.add_argument("--split-seed", type=int, default=0, help="the split's seed [0]")
    parser.add_argument("--shipped", type=Path, default=Path("models/history.json"),
                        help="the shipped history sidecar, to say whether the split is its own")
    parser.add_argument("--out", type=Path, help="write the report JSON here (after each subset)")
    add_quiet(parser)
    args = parser.parse_args(argv)
    subsets = [s for s in args.subsets.split(",") if s]
    unknown = [s for s in subsets if s not in SUBSETS]
    if unknown or not subsets:
        parser.error(f"unknown subset(s) {', '.join(unknown) or '(none)'}: "
                     f"choose from {', '.join(SUBSETS)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s]
    except ValueError:
        parser.error(f"--seeds takes integers separated by commas, not {args.seeds!r}")
    if not seeds:
        parser.error("--seeds: at least one seed")
    if args.epochs is not None and args.epochs < 1:
        parser.error("--epochs must be at least 1")
    for p in (args.train_data, args.fresh):
        if not p.is_file():
            parser.error(f"{p}: no such campaign archive")
    if torch_missing():
        return 2
    report = evaluate(args.train_data, args.fresh, subsets=subsets, seeds=seeds,
                      epochs=args.epochs, split_seed=args.split_seed,
                      shipped_sidecar=args.shipped, out=args.out, progress=not args.quiet)
    print(markdown(report))
    print()
    print(targets_markdown(report))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
