"""Is history worth it? The history model against the stateless one of the same size, on a fresh
mixed-pattern campaign, where hysteresis bites (issue 15, item 2).

``python -m cdmsense.training.history_eval --model models/history.onnx --train-data MIXED
--fresh FRESH_MIXED [--fast models/fast.onnx] --out docs/data/history.json`` scores, on every
trial of the fresh campaign (none of them seen in training):

* ``history``: the shipped ONNX model, fed row by row through the daemon's own
  :class:`~cdmsense.estimator.state.HistoryOnnxModel` (its state carried in and out);
* ``stateless``: the same network and recipe on the readings alone, trained here on the history
  model's own training split (same trials, same seed): the comparison the target is about;
* ``gru``: a small GRU over rows (hidden 32) feeding the same fast-size network, trained here on
  the same split, full trials as sequences — the learned-history alternative;
* ``play``: when the shipped model is not the play features (it is the causal TCN,
  :mod:`~cdmsense.training.history_tcn`), the play features trained here on the same split;
* ``tcn``: when the shipped model is not the TCN, the TCN trained here on the same split;
* ``fast``: the shipped stateless fast model (trained on the paper's loops), for reference;

per row class (bending, straightening, the five rows after a reversal, partial-cycle trials,
every row) with 95 % intervals by trial bootstrap, and the paired reduction of the history model
against the stateless one (the same trials resampled for both), and every predictor's paired
change too. It splits the stateless models' residuals into what is constant per trial and what
the readings' past could predict (:mod:`~cdmsense.training.history_residuals`). It times one
estimate at a time on one thread, the state update included, against the stateless fast model in
the same run, in wall-clock and thread CPU time (``--retime REPORT`` measures only that again).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.model import OnnxModel
from cdmsense.estimator.state import HistoryOnnxModel
from cdmsense.estimator.timing import cpu_time_calls, stream_call, time_calls
from cdmsense.training.dataset import Split, Trial, load_dataset, targets_of
from cdmsense.training.history import HISTORY_CONFIG
from cdmsense.training.history_cli import add_campaigns
from cdmsense.training.stats import BOOTSTRAP_SEED, CI_LEVEL
from cdmsense.training.train import TrainConfig, fit_network

FloatArray = npt.NDArray[np.float64]
TrialPredict = Callable[[Trial], FloatArray]

REPLICATES = 2000
AFTER_REVERSAL_ROWS = 5
GRU_HIDDEN = 32
WIDE_SIGNALS = ("R_L", "R_R", "E_R-E_L")
WIDE_WIDTHS = (0.05, 0.15, 0.5)
GRU_EPOCHS = 120
TARGET_REDUCTION = 0.25
TARGET_P99_US = 100.0
CLASSES: tuple[str, ...] = ("straighten", "bend", "after_reversal", "partial", "all")


# --- row classes --------------------------------------------------------------------------


def reversal_rows(trial: Trial, after: int = AFTER_REVERSAL_ROWS) -> npt.NDArray[np.bool_]:
    """Rows within ``after`` rows of a change in the tendon's direction (holds do not count)."""
    mask = np.zeros(trial.rows, dtype=bool)
    steps = trial.signed_steps
    if steps is None:
        return mask
    last = 0.0
    for i in range(1, trial.rows):
        move = float(np.sign(steps[i] - steps[i - 1]))
        if move == 0:
            continue
        if last != 0 and move != last:
            mask[i:i + after] = True
        last = move
    return mask


def row_classes(trial: Trial) -> dict[str, npt.NDArray[np.bool_]]:
    phase = np.asarray(trial.phase if trial.phase is not None else ("?",) * trial.rows)
    return {"straighten": phase == "straighten", "bend": phase == "bend",
            "after_reversal": reversal_rows(trial),
            "partial": np.full(trial.rows, trial.pattern == "partial"),
            "all": np.ones(trial.rows, dtype=bool)}


# --- statistics ---------------------------------------------------------------------------


def _trial_sums(errors: Sequence[FloatArray], masks: Sequence[npt.NDArray[np.bool_]]
                ) -> tuple[FloatArray, FloatArray]:
    sums = np.array([float(e[m].sum()) for e, m in zip(errors, masks, strict=True)])
    counts = np.array([float(m.sum()) for m in masks])
    return sums, counts


def _resamples(strata: Sequence[int], rng: np.random.Generator, replicates: int
               ) -> npt.NDArray[np.int64]:
    """Trial indices of each replicate: within each section, as many as it has, replaced
    (across all trials when a section has a single one: it has no spread of its own)."""
    strata_arr = np.asarray(strata)
    groups = [np.flatnonzero(strata_arr == s) for s in np.unique(strata_arr)]
    if min(len(g) for g in groups) < 2:
        groups = [np.arange(len(strata_arr))]
    picks = [g[rng.integers(0, len(g), size=(replicates, len(g)))] for g in groups]
    return np.concatenate(picks, axis=1)


def class_summary(errors: dict[str, list[FloatArray]], masks: list[npt.NDArray[np.bool_]],
                  sections: Sequence[int], *, replicates: int = REPLICATES,
                  seed: int = BOOTSTRAP_SEED) -> dict[str, Any]:
    """Each predictor's pooled mean error over the masked rows with its interval over trials,
    and the paired reduction of ``history`` against ``stateless``."""
    present = [i for i, m in enumerate(masks) if m.any()]
    if not present:
        return {"n_rows": 0, "n_trials": 0}
    idx = _resamples([sections[i] for i in present],
                     np.random.default_rng(seed), replicates)
    alpha = (1.0 - CI_LEVEL) / 2.0
    out: dict[str, Any] = {"n_rows": int(sum(masks[i].sum() for i in present)),
                           "n_trials": len(present), "predictors": {}}
    boot: dict[str, FloatArray] = {}
    for name, errs in errors.items():
        sums, counts = _trial_sums([errs[i] for i in present], [masks[i] for i in present])
        mean = float(sums.sum() / counts.sum())
        b = sums[idx].sum(axis=1) / counts[idx].sum(axis=1)
        boot[name] = b
        lo, hi = np.quantile(b, [alpha, 1 - alpha])
        out["predictors"][name] = {"mean_mm": mean, "ci95_mm": [float(lo), float(hi)]}
    if "history" in errors and "stateless" in errors:
        h = out["predictors"]["history"]["mean_mm"]
        s = out["predictors"]["stateless"]["mean_mm"]
        red = 1.0 - boot["history"] / boot["stateless"]
        lo, hi = np.quantile(red, [alpha, 1 - alpha])
        out["reduction_vs_stateless"] = {"value": 1.0 - h / s, "ci95": [float(lo), float(hi)]}
        # every other predictor's paired change too (the same resampled trials)
        out["reductions_vs_stateless"] = {}
        for name in errors:
            if name == "stateless":
                continue
            value = 1.0 - out["predictors"][name]["mean_mm"] / s
            lo, hi = np.quantile(1.0 - boot[name] / boot["stateless"], [alpha, 1 - alpha])
            out["reductions_vs_stateless"][name] = {"value": value,
                                                    "ci95": [float(lo), float(hi)]}
    return out


# --- comparators --------------------------------------------------------------------------


def train_stateless(train: list[Trial], validation: list[Trial], config: TrainConfig,
                    features: Callable[[Trial], FloatArray] | None = None,
                    info: dict[str, Any] | None = None) -> TrialPredict:
    """The history model's recipe on the readings alone (the same size, split and seed);
    ``features``: each trial's columns (default its four readings; an input ablation's
    subset, :mod:`~cdmsense.training.history_ablation`); ``info``, when given, gets the
    epochs run (early stopping) and the best one."""
    from cdmsense.training.export import torch_predict

    cols: Callable[[Trial], FloatArray] = features or (lambda t: t.inputs)
    fitted = fit_network(np.concatenate([cols(t) for t in train]), targets_of(train, "fast"),
                         np.concatenate([cols(t) for t in validation]),
                         targets_of(validation, "fast"), replace(config, name="stateless"),
                         progress=False)
    if info is not None:
        info.update(epochs_run=len(fitted.history.epoch), best_epoch=fitted.best_epoch)
    return lambda t: torch_predict(fitted.module, cols(t))


def train_play_variant(train: list[Trial], validation: list[Trial], config: TrainConfig,
                       signals: tuple[str, ...], widths: tuple[float, ...]) -> TrialPredict:
    """The history model's recipe with other play features (an ablation of the shipped
    choice), scored with the features computed over each trial's rows (no export)."""
    from cdmsense.training.export import torch_predict
    from cdmsense.training.history import history_inputs
    from cdmsense.training.history_features import HistorySpec, with_history

    spec = HistorySpec.fit(np.concatenate([t.inputs for t in train]), widths, signals)
    fitted = fit_network(history_inputs(train, spec), targets_of(train, "fast"),
                         history_inputs(validation, spec), targets_of(validation, "fast"),
                         replace(config, name="play-variant"), progress=False)
    return lambda t: torch_predict(fitted.module, with_history(t.inputs, spec))


def train_gru(train: list[Trial], validation: list[Trial], config: TrainConfig, *,
              hidden: int = GRU_HIDDEN, epochs: int = GRU_EPOCHS) -> TrialPredict:
    """A GRU over each trial's rows feeding the fast-size network (readings and hidden state
    in); whole trials as sequences, padded and masked; the best validation epoch kept."""
    import torch
    from torch import nn

    from cdmsense.training.network import CalibrationNet
    from cdmsense.training.train import fit_normalisation

    torch.manual_seed(config.seed)
    x_all = np.concatenate([t.inputs for t in train])
    y_all = targets_of(train, "fast")
    norm = fit_normalisation(x_all, y_all)

    def batch(trials: list[Trial]) -> tuple[Any, Any, Any]:
        n = max(t.rows for t in trials)
        x = np.zeros((len(trials), n, 4))
        y = np.zeros((len(trials), n, 2))
        m = np.zeros((len(trials), n))
        for i, t in enumerate(trials):
            x[i, :t.rows] = (t.inputs - norm.x_mean) @ norm.x_whiten
            y[i, :t.rows] = (targets_of([t], "fast") - norm.y_mean) / norm.y_scale
            m[i, :t.rows] = 1.0
        return (torch.tensor(x, dtype=torch.float32), torch.tensor(y, dtype=torch.float32),
                torch.tensor(m, dtype=torch.float32))

    class GruNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.gru = nn.GRU(4, hidden, batch_first=True)
            self.head = CalibrationNet(2, config.resolved_width, inputs=4 + hidden)

        def forward(self, z: Any) -> Any:
            h, _ = self.gru(z)
            return self.head(torch.cat([z, h], dim=2))

    net = GruNet()
    xt, yt, mt = batch(train)
    xv, yv, mv = batch(validation)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=epochs)
    best, best_state = math.inf, None
    gen = torch.Generator().manual_seed(config.seed)
    for _ in range(epochs):
        net.train()
        opt.zero_grad(set_to_none=True)
        noisy = xt + config.input_noise * torch.randn(xt.shape, generator=gen)
        loss: Any = (((net(noisy) - yt) ** 2).sum(dim=2) * mt).sum() / mt.sum()
        loss.backward()
        opt.step()
        sched.step()
        net.eval()
        with torch.no_grad():
            val = float((((net(xv) - yv) ** 2).sum(dim=2) * mv).sum() / mv.sum())
        if val < best:
            best, best_state = val, {k: v.detach().clone() for k, v in net.state_dict().items()}
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()

    def predict(t: Trial) -> FloatArray:
        z = torch.tensor(((t.inputs - norm.x_mean) @ norm.x_whiten)[None], dtype=torch.float32)
        with torch.no_grad():
            out = net(z).numpy()[0]
        return np.asarray(out * norm.y_scale + norm.y_mean, dtype=np.float64)

    return predict


# --- timing -------------------------------------------------------------------------------


def timing(history: HistoryOnnxModel, fast: OnnxModel | None, x: FloatArray, calls: int
           ) -> dict[str, Any]:
    """One estimate at a time, one thread, the state update included; the stateless fast
    model in the same run."""
    from cdmsense.estimator import Estimator

    rows: dict[str, Any] = {"history (HistoryOnnxModel.predict_one, state in and out)":
                            time_calls(history.predict_one, x, calls)}
    if fast is not None:
        rows["fast (OnnxModel.predict_one, stateless)"] = time_calls(fast.predict_one, x, calls)
        # cpu_clock: as the daemon builds its estimator (compose.build_services).
        stateless = Estimator([fast.path.parent], active=fast.path, cpu_clock=True)
        rows["fast (Estimator.predict, stateless)"] = time_calls(
            lambda a, b, c, d: stateless.predict(a, b, c, d, 3), x, calls)
    daemon_call = stream_call(Estimator([history.path.parent], active=history.path,
                                        cpu_clock=True))

    rows["history (Estimator.note_seq + predict, as the stream calls it)"] = time_calls(
        daemon_call, x, calls)
    # The same two daemon paths in the thread's CPU time: on a shared machine the wall-clock
    # p99 measures its load (a preempted call), this measures the code.
    rows["history (Estimator.note_seq + predict), thread CPU time"] = cpu_time_calls(
        daemon_call, x, calls)
    if fast is not None:
        rows["fast (Estimator.predict, stateless), thread CPU time"] = cpu_time_calls(
            lambda a, b, c, d: stateless.predict(a, b, c, d, 3), x, calls)
    history.reset()
    return {"rows": rows, "calls": calls, "threads": 1, "cpu_count": os.cpu_count(),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


# --- the whole evaluation -----------------------------------------------------------------


def evaluate(model_path: Path, train_data: Path, fresh_data: Path, fast_path: Path | None,
             *, gru: bool = True, tcn: bool = True, calls: int = 20000,
             progress: bool = True) -> dict[str, Any]:
    t0 = time.perf_counter()
    history = HistoryOnnxModel(model_path)
    sc = history.sidecar.raw
    data = load_dataset(train_data)
    if data.content_sha256 != sc["dataset"]["content_sha256"]:
        raise SystemExit(f"{train_data} is not the dataset {model_path.name} was trained on "
                         f"(content sha256 differs): rebuild it with make model's seed")
    split = Split.from_dict(sc["split"])
    tr, va = data.subset(split.train), data.subset(split.validation)
    cfg = replace(HISTORY_CONFIG, seed=split.seed)
    predictors: dict[str, TrialPredict] = {"history": lambda t: history.predict_sequence(
        t.inputs)}

    def say(msg: str) -> None:
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr)

    say("training the stateless comparator (same size, split, recipe)")
    predictors["stateless"] = train_stateless(tr, va, cfg)
    say("training the wide play ablation")
    predictors["play-wide"] = train_play_variant(tr, va, cfg, WIDE_SIGNALS, WIDE_WIDTHS)
    if gru:
        say("training the GRU comparator")
        predictors["gru"] = train_gru(tr, va, cfg)
    shipped_kind = sc.get("history", {}).get("kind", "play")
    if shipped_kind != "play":  # the play features, as shipped before the TCN
        from cdmsense.training.history_features import PLAY_WIDTHS, SIGNALS

        say("training the play-feature comparator")
        predictors["play"] = train_play_variant(tr, va, cfg, SIGNALS, PLAY_WIDTHS)
    if tcn and shipped_kind != "tcn":
        from cdmsense.training.history_tcn import fit_tcn, tcn_predict

        say("training the TCN comparator")
        predictors["tcn"] = tcn_predict(fit_tcn(tr, va, cfg, say=say))
    fast = OnnxModel(fast_path) if fast_path is not None else None
    if fast is not None:
        predictors["fast"] = lambda t: fast.predict(t.inputs)
    fresh = load_dataset(fresh_data)
    trials = list(fresh.trials)
    say(f"scoring {len(trials)} fresh trials")
    errors: dict[str, list[FloatArray]] = {name: [] for name in predictors}
    for t in trials:
        truth = targets_of([t], "fast")
        for name, predict in predictors.items():
            errors[name].append(np.linalg.norm(predict(t) - truth, axis=1))
    classes = [row_classes(t) for t in trials]
    sections = [t.section for t in trials]
    by_class = {c: class_summary(errors, [m[c] for m in classes], sections) for c in CLASSES}
    patterns = sorted({t.pattern or "?" for t in trials})
    by_pattern = {p: class_summary(errors, [np.full(t.rows, (t.pattern or "?") == p)
                                            for t in trials], sections) for p in patterns}
    from cdmsense.training.history_residuals import analyse

    say("where the stateless errors are (residual analysis)")
    residuals = {"analyses": [analyse(trials, predictors[n], n)
                              for n in ("stateless", "fast") if n in predictors]}
    x_time = np.concatenate([t.inputs for t in trials])
    say("timing")
    times = timing(history, fast, x_time, calls)
    straight = by_class["straighten"]["reduction_vs_stateless"]
    p99 = times["rows"]["history (Estimator.note_seq + predict, as the stream calls it)"][
        "p99_us"]
    return {
        "model": {"path": str(model_path), "sha256": sc["onnx_sha256"],
                  "parameters": sc["architecture"]["parameters"],
                  "state_width": sc["state"]["width"]},
        "train_data": {"path": str(train_data), "content_sha256": data.content_sha256,
                       "trials": len(data.trials), "split": split.as_dict()},
        "fresh": fresh.describe() | {"patterns": patterns},
        "twin_figures": "every error here is a property of the digital twin (its friction "
                        "hysteresis, sensor and rack models), not of a rig",
        "predictors": {
            "history": "shipped models/history.onnx: "
                       + (", ".join(sc["history"]["features"]) if "features" in sc["history"]
                          else str(sc["architecture"]["type"]))
                       + " + the width-128 network, ONNX step by step",
            "play": "one play on E_R-E_L (0.05 SD) + the width-128 network (the history "
                    "model shipped before the TCN), same split",
            "stateless": "the same network and recipe without the features, same split",
            "play-wide": f"ablation: plays on {', '.join(WIDE_SIGNALS)} at half-widths "
                         f"{WIDE_WIDTHS} SD, same recipe and split",
            "gru": f"GRU (hidden {GRU_HIDDEN}) over rows + the width-128 network, same split",
            "tcn": "causal TCN (kernel 2, dilations 1, 2, 4: 8 rows; 32 channels) + the "
                   "width-128 network, same split (training/history_tcn.py)",
            "fast": "shipped models/fast.onnx (stateless, trained on the paper's loops)",
        } | ({} if gru else {"gru": None}) | ({} if tcn and shipped_kind != "tcn"
                                              else {"tcn": None})
        | ({"play": None} if shipped_kind == "play" else {}),
        "classes": {"straighten": "rows while the tendon target falls",
                    "bend": "rows while it rises (or holds after rising)",
                    "after_reversal": f"the {AFTER_REVERSAL_ROWS} rows from each change of the "
                                      "tendon's direction",
                    "partial": "trials with partial cycles",
                    "all": "every row"},
        "by_class": by_class,
        "by_pattern": by_pattern,
        "residuals": residuals,
        "timing": times,
        "targets": {
            "straighten_reduction": {"target": TARGET_REDUCTION, "value": straight["value"],
                                     "ci95": straight["ci95"],
                                     "met": straight["value"] >= TARGET_REDUCTION},
            "p99_us": {"target": TARGET_P99_US, "value": p99, "met": p99 <= TARGET_P99_US}},
        "seconds": round(time.perf_counter() - t0, 1),
    }


DAEMON_ROW = "history (Estimator.note_seq + predict, as the stream calls it)"


def median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Of several timing runs, the one whose daemon-path p99 is the median (the upper one of
    an even count), with every run's p99 beside it: one run's p99 on a shared virtual machine
    moves by tens of µs between runs, so a single run can be picked to pass or to fail."""
    p99s = [r["rows"][DAEMON_ROW]["p99_us"] for r in runs]
    order = sorted(range(len(runs)), key=lambda i: p99s[i])
    chosen = dict(runs[order[len(order) // 2]])
    chosen["runs"] = len(runs)
    chosen["runs_p99_us"] = [round(v, 1) for v in p99s]
    return chosen


def retime(report: dict[str, Any], model_path: Path, fresh_data: Path, fast_path: Path | None,
           calls: int, runs: int = 1) -> dict[str, Any]:
    """The report with its timing (and the p99 target) measured again, accuracy untouched:
    latency on a shared machine depends on its load, so it can be re-measured when quiet;
    with ``runs`` > 1 the target is judged on the median run (:func:`median_run`)."""
    history = HistoryOnnxModel(model_path)
    if history.sidecar.raw["onnx_sha256"] != report["model"]["sha256"]:
        raise SystemExit(f"{model_path} is not the model this report scored (sha256 differs)")
    fast = OnnxModel(fast_path) if fast_path is not None else None
    x = np.concatenate([t.inputs for t in load_dataset(fresh_data).trials])
    times = median_run([timing(history, fast, x, calls) for _ in range(max(1, runs))])
    p99 = times["rows"][DAEMON_ROW]["p99_us"]
    out = dict(report)
    out["timing"] = times
    out["targets"] = dict(report["targets"]) | {
        "p99_us": {"target": TARGET_P99_US, "value": p99, "met": p99 <= TARGET_P99_US}}
    return out


def markdown(report: dict[str, Any]) -> str:
    """The accuracy table: per row class, each predictor's mean error and interval."""
    names = list(next(iter(report["by_class"].values()))["predictors"])
    head = ("| rows | trials | " + " | ".join(f"{n} (mm)" for n in names)
            + " | history vs stateless |")
    lines = [head, "|" + "---|" * (len(names) + 3)]
    for cls, s in report["by_class"].items():
        if not s.get("n_rows"):
            continue
        cells = []
        for n in names:
            p = s["predictors"][n]
            cells.append(f"{p['mean_mm']:.3f} [{p['ci95_mm'][0]:.3f}, {p['ci95_mm'][1]:.3f}]")
        r = s["reduction_vs_stateless"]
        lines.append(f"| {cls} ({s['n_rows']}) | {s['n_trials']} | " + " | ".join(cells)
                     + f" | {-100 * r['value']:+.1f} % [{-100 * r['ci95'][1]:+.1f}, "
                       f"{-100 * r['ci95'][0]:+.1f}] |")
    return "\n".join(lines)


def reductions_markdown(report: dict[str, Any]) -> str:
    """Every predictor's paired change against the stateless network, per row class
    (negative = lower error than stateless; 95 % interval over trials)."""
    first = next(iter(report["by_class"].values()))
    names = list(first.get("reductions_vs_stateless", {}))
    lines = ["| rows | " + " | ".join(f"{n} vs stateless" for n in names) + " |",
             "|" + "---|" * (len(names) + 1)]
    for cls, s in report["by_class"].items():
        red = s.get("reductions_vs_stateless")
        if not s.get("n_rows") or not red:
            continue
        cells = [f"{-100 * red[n]['value']:+.1f} % [{-100 * red[n]['ci95'][1]:+.1f}, "
                 f"{-100 * red[n]['ci95'][0]:+.1f}]" for n in names]
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def timing_markdown(report: dict[str, Any]) -> str:
    t = report["timing"]
    lines = ["| one estimate, one thread | p50 (µs) | p99 (µs) |", "|---|---|---|"]
    for what, r in t["rows"].items():
        lines.append(f"| {what} | {r['p50_us']:.1f} | {r['p99_us']:.1f} |")
    return "\n".join(lines)


def targets_markdown(report: dict[str, Any]) -> str:
    """Issue 15's target for the history model, against this report."""
    t = report["targets"]
    red = t["straighten_reduction"]
    p99 = t["p99_us"]
    lo, hi = red["ci95"]
    cpu_row = report["timing"]["rows"].get(
        "history (Estimator.note_seq + predict), thread CPU time")
    cpu = "" if cpu_row is None else f"; its thread CPU time p99 {cpu_row['p99_us']:.1f} µs"
    every = report["timing"].get("runs_p99_us") or []
    runs = "" if len(every) < 2 else (
        f", the median of {len(every)} runs (their p99s {min(every):.1f}–{max(every):.1f} µs)")
    lines = [
        "| target | measured | met |", "|---|---|---|",
        f"| straightening rows: the history model's error ≥ {100 * red['target']:.0f} % below "
        f"the stateless one's (a change ≤ {-100 * red['target']:.0f} %) | "
        f"{-100 * red['value']:+.1f} % [{-100 * hi:+.1f}, {-100 * lo:+.1f}] | "
        f"{'yes' if red['met'] else '**no**'} |",
        f"| p99 per estimate in the daemon, one thread ≤ {p99['target']:.0f} µs: calls back to "
        f"back | {p99['value']:.1f} µs (load {report['timing']['load_avg_1min']}){runs}{cpu} | "
        f"{'yes' if p99['met'] else '**no**'} |"]
    paced = report.get("timing_paced")
    if paced is not None:
        lines.append(_paced_target_row(paced, p99["target"]))
    return "\n".join(lines)


def _paced_target_row(paced: dict[str, Any], target_us: float) -> str:
    """The same target at the daemon's pace, beside the numpy reference's slowdown."""
    from cdmsense.training.history_pace import slowdowns

    gap = f"{paced['gap_ms']:g} ms apart"
    rows = paced["rows"]
    history = rows[f"history (Estimator.note_seq + predict), {gap}"]
    slower = slowdowns(paced)
    ref = slower["numpy reference: three 128x128 matmuls, no ONNX"]
    own = slower["history (Estimator.note_seq + predict)"]
    met = history["p99_us"] <= target_us
    return (f"| the same, at the daemon's pace: one call {gap} (20 Hz) | "
            f"{history['p99_us']:.1f} µs (load {paced['load_avg_1min']}), {own:.0f}× its p99 back "
            f"to back; a numpy reference with no ONNX in it {ref:.0f}× slower the same way: the "
            f"machine's caches after a gap, not the model | "
            f"{'yes' if met else '**no**, on this VM'} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/history.onnx"))
    add_campaigns(parser, train_help="the mixed campaign the history model was trained on",
                  fresh_help="a fresh mixed-pattern campaign (another seed)",
                  train_required=False)
    parser.add_argument("--fast", type=Path, default=Path("models/fast.onnx"),
                        help="the shipped stateless model for reference ('' for none)")
    parser.add_argument("--no-gru", action="store_true", help="skip the GRU comparator")
    parser.add_argument("--no-tcn", action="store_true", help="skip the TCN comparator")
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per row")
    parser.add_argument("--out", type=Path, help="write the report JSON here")
    parser.add_argument("--runs", type=int, default=1,
                        help="with --retime: timing runs; the target is judged on the median")
    parser.add_argument("--retime", type=Path, metavar="REPORT",
                        help="only measure the latency again into this report (written to "
                             "--out, or back to REPORT); --train-data is then not read")
    args = parser.parse_args(argv)
    fast = args.fast if str(args.fast) and args.fast.is_file() else None
    if args.retime is not None:
        report = retime(json.loads(args.retime.read_text()), args.model, args.fresh, fast,
                        args.calls, args.runs)
        (args.out or args.retime).write_text(json.dumps(report, indent=2) + "\n")
        print(timing_markdown(report))
        print()
        print(targets_markdown(report))
        return 0
    if args.train_data is None:
        parser.error("--train-data is required (except with --retime)")
    report = evaluate(args.model, args.train_data, args.fresh, fast, gru=not args.no_gru,
                      tcn=not args.no_tcn,
                      calls=args.calls)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(markdown(report))
    print()
    print(timing_markdown(report))
    from cdmsense.training.history_residuals import bins_markdown
    from cdmsense.training.history_residuals import markdown as residuals_markdown

    print()
    print(residuals_markdown(report["residuals"]))
    print()
    print(bins_markdown(report["residuals"]))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
