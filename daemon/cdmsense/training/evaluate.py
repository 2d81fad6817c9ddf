"""Evaluation like the paper: Table I, R², baselines side by side, Fig. 7 and Fig. 8.

``cdmsense evaluate --model M --csv DIR [--json]`` (:func:`evaluate_command`) runs the ONNX model
(through the daemon's own :class:`~cdmsense.estimator.model.OnnxModel`, so no torch is needed)
on a dataset and writes ``<model>.report[-<data>].md`` and ``.json`` beside the model, plus the
figures. Which rows count:

* the model's own dataset (same content hash as in the sidecar): its test trials; the baselines
  are fitted on its training trials;
* another dataset, with the model's training data still at the sidecar's path: every trial;
  the baselines are fitted on the model's training trials;
* another dataset otherwise: it is split by trial with the model's seed; the baselines are
  fitted on its training part and everything is scored on its test part.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.model import OnnxModel
from cdmsense.estimator.sidecar import ModelError
from cdmsense.training.baselines import fit_baselines
from cdmsense.training.dataset import (
    Dataset,
    DatasetError,
    Split,
    Trial,
    Variant,
    inputs_of,
    load_dataset,
    sections_of,
    split_by_trial,
    targets_of,
)
from cdmsense.training.metrics import PAPER_TABLE_I, markdown_table, table_i

FloatArray = npt.NDArray[np.float64]
Predict = Callable[[FloatArray], FloatArray]


def score(trials: Sequence[Trial], variant: str, predict: Predict) -> dict[str, Any]:
    v: Variant = "full" if variant == "full" else "paper"
    x, y = inputs_of(trials), targets_of(trials, v)
    return table_i(y, predict(x), sections_of(trials), v == "full")


def evaluate_predictions(dataset: Dataset, split: Split, variant: str,
                         predict: Predict) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for part, names in (("test", split.test), ("validation", split.validation),
                        ("train", split.train)):
        if names:
            out[part] = score(dataset.subset(names), variant, predict)
    return out


def baseline_rows(train: Sequence[Trial], evaluate_on: Sequence[Trial],
                  variant: str) -> list[dict[str, Any]]:
    v: Variant = "full" if variant == "full" else "paper"
    rows = []
    for b in fit_baselines(inputs_of(train), targets_of(train, v)):
        rows.append({"name": b.name, **score(evaluate_on, variant, b.predict)})
    return rows


def _evaluation_plan(model: OnnxModel, data: Dataset) -> tuple[list[Trial], list[Trial], str]:
    """(trials to score, trials to fit the baselines on, what was done)."""
    sc = model.sidecar.raw
    ds = sc.get("dataset", {})
    split_raw = sc.get("split")
    split = Split.from_dict(split_raw) if split_raw else None
    if split is not None and ds.get("content_sha256") == data.content_sha256:
        return (data.subset(split.test), data.subset(split.train),
                "the model's own dataset: its held-out test trials; baselines fitted on its "
                "training trials")
    digests: dict[str, str] = ds.get("trial_digests") or {}
    seen = ({digests[n] for n in (*split.train, *split.validation) if n in digests}
            if split is not None else set())
    trained = {digests[n] for n in split.train if n in digests} if split is not None else set()
    unseen = [t for t in data.trials if t.digest not in seen]
    known_train = [t for t in data.trials if t.digest in trained]
    skipped = len(data.trials) - len(unseen)
    note = (f" ({skipped} trial(s) the model was trained or validated on left out)"
            if skipped else "")
    if not unseen:
        raise DatasetError(f"{data.path}: every trial in it was used to train or validate "
                           f"{model.name}; nothing held out to evaluate on")
    train_data: Dataset | None = None
    path = ds.get("path")
    if split is not None and path and Path(path).exists():
        try:
            candidate = load_dataset(Path(path))
            if candidate.content_sha256 == ds.get("content_sha256"):
                train_data = candidate
        except DatasetError:
            train_data = None
    if train_data is not None and split is not None:
        return (unseen, train_data.subset(split.train),
                f"every trial of this dataset{note}; baselines fitted on the model's training "
                f"trials ({path})")
    if known_train:
        return (unseen, known_train,
                f"every trial of this dataset{note}; baselines fitted on the model's training "
                f"trials found in it")
    seed = split.seed if split is not None else 0
    own = split_by_trial(unseen, seed)
    test = [t for t in unseen if t.name in own.test] or unseen
    return (test, [t for t in unseen if t.name in own.train],
            f"the model's training data is not at hand: this dataset split by trial (seed "
            f"{seed}); everything scored on its test trials, baselines fitted on its training "
            f"trials")


def _drive(trial: Trial) -> tuple[FloatArray, str]:
    if trial.signed_steps is not None:
        return trial.signed_steps, "commanded tendon steps (+A / −B)"
    return (trial.inputs[:, 3] - trial.inputs[:, 2]) / 2.0, "(E_R − E_L)/2, mm (bend at the sensor)"


def _first_per_section(trials: Sequence[Trial]) -> dict[int, Trial]:
    out: dict[int, Trial] = {}
    for t in sorted(trials, key=lambda t: t.name):
        out.setdefault(t.section, t)
    return out


def _pose_indices(trial: Trial, count: int = 7) -> list[int]:
    """Row positions of a few poses across ±90° (bend phase when known)."""
    if trial.signed_steps is not None and trial.phase is not None:
        wanted = (-1440, -960, -480, 0, 480, 960, 1440)
        out = []
        for w in wanted:
            hits = [i for i in range(trial.rows)
                    if trial.phase[i] == "bend" and trial.signed_steps[i] == w]
            if hits:
                out.append(hits[0])
        if len(out) >= 3:
            return out
    return [int(i) for i in np.linspace(0, trial.rows - 1, count)]


def figure_data(trials: Sequence[Trial], variant: str,
                predict: Predict) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(Fig. 7 scans, Fig. 8 shapes) from the scored trials."""
    per = _first_per_section(trials)
    scans = []
    for section, t in sorted(per.items()):
        pred = predict(t.inputs)
        k = section - 1
        p = pred.reshape(-1, 5, 2)[:, k, :] if variant == "full" else pred
        drive, label = _drive(t)
        scans.append({"section": section, "truth": t.joints_mm[:, k, :], "pred": p,
                      "drive": drive, "drive_label": label})
    shapes: list[dict[str, Any]] = []
    if variant == "full" and per:
        t = per[min(per)]
        pred = predict(t.inputs).reshape(-1, 5, 2)
        drive, _ = _drive(t)
        for i in _pose_indices(t):
            shapes.append({"label": f"{drive[i]:+.0f}", "truth": t.joints_mm[i],
                           "pred": pred[i]})
    elif len(per) == 5:
        # The paper's reconstruction: each joint from the trial with the sensor at its section,
        # at the same row of the common step plan.
        ref = per[1]
        preds = {s: predict(t.inputs) for s, t in per.items()}
        n = min(t.rows for t in per.values())
        drive, _ = _drive(ref)
        for i in _pose_indices(ref):
            if i >= n:
                continue
            truth = np.array([per[s].joints_mm[i, s - 1] for s in range(1, 6)])
            pred = np.array([preds[s][i] for s in range(1, 6)])
            shapes.append({"label": f"{drive[i]:+.0f}", "truth": truth, "pred": pred})
    return scans, shapes


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, np.floating | np.integer):
        return _jsonable(obj.item())
    return obj


def build_report(model: OnnxModel, data: Dataset,
                 split: Split | None = None) -> tuple[dict[str, Any], list[Trial], str]:
    if split is not None:
        test, train = data.subset(split.test), data.subset(split.train)
        how = "held-out test trials of the training split; baselines fitted on its training trials"
    else:
        test, train, how = _evaluation_plan(model, data)
    variant = model.sidecar.variant
    model_row = {"name": f"{model.name} (this model)", **score(test, variant, model.predict)}
    rows = [model_row, *baseline_rows(train, test, variant), dict(PAPER_TABLE_I)]
    sc = model.sidecar.raw
    report = {
        "model": model.name, "path": str(model.path), "variant": variant,
        "architecture": sc.get("architecture"),
        "trained_on": sc.get("dataset"),
        "evaluated_on": {**data.describe(), "how": how, "trials": [t.name for t in test],
                         "rows": sum(t.rows for t in test)},
        "table_i": rows,
        "definitions": {
            "joint error": "Euclidean distance between estimated and camera (x, y), mm",
            "per joint": "paper/fast models: samples with the sensor at that joint's section;"
                         " full model: that joint of every sample",
            "se_mm": "standard deviation / sqrt(n)", "sd_mm": "standard deviation (ddof 1)",
            "r2": "1 - SS_res/SS_tot per output coordinate, averaged",
        },
    }
    return _jsonable(report), test, how


def report_markdown(report: dict[str, Any]) -> str:
    ev = report["evaluated_on"]
    arch = report.get("architecture") or {}
    trained = report.get("trained_on") or {}
    lines = [
        f"# Evaluation of `{report['model']}` ({report['variant']})", "",
        f"Architecture: {arch.get('layers', '?')}, {arch.get('parameters', '?')} parameters, "
        f"{arch.get('precision', '?')}.", "",
        f"Trained on: `{trained.get('path')}` ({trained.get('source')}, manifest sha256 "
        f"`{str(trained.get('manifest_sha256'))[:16]}`).", "",
        f"Evaluated on: `{ev['path']}` — {ev['how']}: {len(ev['trials'])} trials, "
        f"{ev['rows']} rows ({', '.join(ev['trials'])}).", "",
        "## Table I — joint error (mm)", "",
        markdown_table(report["table_i"]), "",
        "Mean: mean Euclidean joint error. SE: SD/√n. SD: standard deviation of the errors "
        "(the paper's \"standard error\" is most likely this). Per joint for the paper/fast "
        "model: the samples with the sensor at that joint's section; for the full-shape "
        "model: that joint of every sample. R²: per output coordinate, averaged.", "",
    ]
    figs = report.get("figures") or []
    if figs:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figs] + [""]
    return "\n".join(lines)


def write_report(onnx_path: Path, data: Dataset, split: Split | None = None,
                 suffix: str = "", model: OnnxModel | None = None) -> list[Path]:
    """Report (Markdown + JSON) and Fig. 7/8 beside the model; returns the paths written."""
    from cdmsense.training.plots import plot_scans, plot_shapes

    model = model or OnnxModel(onnx_path)
    report, test, _ = build_report(model, data, split)
    base = onnx_path.with_suffix("")
    stem = f"{base.name}.report{suffix}"
    out_dir = onnx_path.parent
    scans, shapes = figure_data(test, model.sidecar.variant, model.predict)
    figs: list[Path] = []
    total = report["table_i"][0]["total_mean_mm"]
    title = f"{model.name}: mean joint error {total:.3f} mm on {len(test)} test trials"
    if scans:
        figs.append(plot_scans(scans, out_dir / f"{base.name}{suffix}.fig7.png", title))
    if shapes:
        figs.append(plot_shapes(shapes, out_dir / f"{base.name}{suffix}.fig8.png", title))
    report["figures"] = [p.name for p in figs]
    md = out_dir / f"{stem}.md"
    js = out_dir / f"{stem}.json"
    md.write_text(report_markdown(report))
    js.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    return [md, js, *figs]


def evaluate_command(model: Path, csv: Path, as_json: bool) -> int:
    """``cdmsense evaluate --model M --csv DIR [--json]``: print Table I, write the report."""
    try:
        onnx = OnnxModel(Path(model))
        data = load_dataset(Path(csv))
        own = onnx.sidecar.raw.get("dataset", {}).get("content_sha256") == data.content_sha256
        suffix = "" if own else f"-{Path(csv).stem}"
        paths = write_report(onnx.path, data, None, suffix, model=onnx)
    except (ModelError, DatasetError) as exc:
        print(f"cdmsense evaluate: {exc}", file=sys.stderr)
        return 1
    report = json.loads(paths[1].read_text())
    if as_json:
        print(json.dumps(report, indent=2))
    else:
        print(report_markdown(report))
        print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0
