"""The history-aware model (issue 15, item 2): the fast-size network fed motion-history features.

``python -m cdmsense.training.history build --data MIXED_CAMPAIGN --out models`` (part of
``make model``) trains ``history``: the fast model's recipe (width 128, two residual blocks, the
same optimiser, schedule, noise and early stopping, :func:`~cdmsense.training.train.fit_network`)
on the readings plus the play-operator features of :mod:`~cdmsense.training.history_features`,
computed over each trial's rows in order, on a seeded split by trial of a ``--pattern mixed``
campaign (partial cycles, reversals, holds: where hysteresis bites).

The exported graph holds the state update: inputs ``rfs_encoders`` ``[1, 4]`` and ``state_in``
``[1, S]``, outputs ``joints_mm`` ``[1, 2]`` and ``state_out`` ``[1, S]`` (a "started" flag and
the play values; all zeros is "no history"). The daemon feeds it sample by sample
(:mod:`cdmsense.estimator.state`). Before anything is written the ONNX graph is run step by step
over every test trial and compared with the torch module: a difference above
``MAX_EXPORT_DIFF_MM`` refuses the export.

:mod:`cdmsense.training.history_eval` compares it on a fresh campaign with the stateless model
of the same size, a small GRU over rows, and the shipped fast model.
"""

from __future__ import annotations

import io
import platform
import time
import warnings
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense import __version__
from cdmsense.estimator.sidecar import INPUT_NAME, OUTPUT_NAME
from cdmsense.estimator.state import STATE_IN, STATE_OUT
from cdmsense.training.dataset import (
    Dataset,
    Split,
    Trial,
    load_dataset,
    split_by_trial,
    targets_of,
)
from cdmsense.training.history_cli import add_quiet, build_parser, torch_missing
from cdmsense.training.history_features import (
    PLAY_WIDTHS,
    SIGNALS,
    HistorySpec,
    feature_names,
    with_history,
)
from cdmsense.training.train import VARIANT_DEFAULTS, Fitted, TrainConfig, fit_network

FloatArray = npt.NDArray[np.float64]

NAME = "history"
MAX_EXPORT_DIFF_MM = 1e-3
OPSET = 17
# The fast model's recipe; 60 epochs instead of 80 keep `make model` within its budget (the
# validation loss has flattened by then on the mixed campaign).
HISTORY_CONFIG = replace(TrainConfig(variant="fast", **VARIANT_DEFAULTS["fast"], threads=1,
                                     name=NAME), epochs=60)


def history_inputs(trials: list[Trial], spec: HistorySpec) -> FloatArray:
    """Every trial's rows with their features (computed within the trial, in order)."""
    if not trials:
        return np.zeros((0, 4 + spec.n_features))
    return np.concatenate([with_history(t.inputs, spec) for t in trials])


def step_module(fitted: Fitted, spec: HistorySpec) -> Any:
    """The exported graph: (readings, state) -> (joint, new state), around the fitted net."""
    import torch
    from torch import nn

    class HistoryStep(nn.Module):
        def __init__(self, inner: Any) -> None:
            super().__init__()
            self.inner = inner  # the Whitened net: (readings, features) raw in, mm out
            self.register_buffer("u_mean", torch.tensor(spec.mean, dtype=torch.float32))
            self.register_buffer("u_proj", torch.tensor(spec.proj, dtype=torch.float32))
            self.register_buffer("band", torch.tensor(spec.band, dtype=torch.float32))
            self.k = len(spec.widths)

        def forward(self, x: Any, state: Any) -> tuple[Any, Any]:
            proj: Any = self.u_proj
            u = torch.matmul(x - self.u_mean, proj)  # [B, 3]
            # [B, S·K], signal-major; one width (the shipped choice): no Tile/Flatten in the
            # graph, each node costs the daemon ~0.5 µs an estimate
            u_rep = u if self.k == 1 else torch.repeat_interleave(u, self.k, dim=1)
            started = state[:, :1]
            prev = started * state[:, 1:] + (1.0 - started) * u_rep
            band: Any = self.band
            p = torch.minimum(torch.maximum(prev, u_rep - band), u_rep + band)
            y = self.inner(torch.cat([x, (u_rep - p) / band], dim=1))
            return y, torch.cat([torch.ones_like(started), p], dim=1)

    return HistoryStep(fitted.module).eval()


def torch_sequence(module: Any, x: FloatArray, state_width: int) -> FloatArray:
    """The step module over one trial's rows, from no history (float64 outputs)."""
    import torch

    state = torch.zeros(1, state_width)
    out = np.empty((len(x), 2))
    with torch.no_grad():
        for i, row in enumerate(torch.tensor(np.asarray(x), dtype=torch.float32)):
            y, state = module(row.reshape(1, 4), state)
            out[i] = y.numpy()[0]
    return out


def export_bytes(module: Any, state_width: int) -> bytes:
    import onnx
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export: Any = torch.onnx.export
        export(module, (torch.zeros(1, 4), torch.zeros(1, state_width)), buf,
               input_names=[INPUT_NAME, STATE_IN], output_names=[OUTPUT_NAME, STATE_OUT],
               dynamic_axes={n: {0: "batch"} for n in (INPUT_NAME, STATE_IN, OUTPUT_NAME,
                                                        STATE_OUT)},
               opset_version=OPSET, dynamo=False)
    data = buf.getvalue()
    onnx.checker.check_model(onnx.load_from_string(data))
    return data


def ort_sequence(data: bytes, x: FloatArray, state_width: int) -> FloatArray:
    """The ONNX graph run one row at a time over one trial, its state fed back."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
    state = np.zeros((1, state_width), dtype=np.float32)
    out = np.empty((len(x), 2))
    for i, row in enumerate(np.asarray(x, dtype=np.float32)):
        y, state = sess.run([OUTPUT_NAME, STATE_OUT], {INPUT_NAME: row.reshape(1, 4),
                                                       STATE_IN: state})
        out[i] = y[0]
    return out


def train_history(data: Dataset | Path, out_dir: Path, config: TrainConfig = HISTORY_CONFIG,
                  *, progress: bool = True, signals: tuple[str, ...] = SIGNALS,
                  widths: tuple[float, ...] = PLAY_WIDTHS) -> tuple[Path, dict[str, Any], Any]:
    """Train, export (checked step by step against torch) and write ``<name>.onnx/.json``;
    returns the ONNX path, the sidecar and the torch step module."""
    import torch

    from cdmsense.training.export import sidecar_io, write_model
    from cdmsense.training.network import parameter_count
    from cdmsense.training.stats import error_table, table

    t0 = time.perf_counter()
    dataset = data if isinstance(data, Dataset) else load_dataset(data)
    split = split_by_trial(dataset.trials, config.seed,
                           validation_fraction=config.validation_fraction,
                           test_fraction=config.test_fraction)
    tr, va, te = (dataset.subset(split.train), dataset.subset(split.validation),
                  dataset.subset(split.test))
    va = va or tr
    te = te or va
    spec = HistorySpec.fit(np.concatenate([t.inputs for t in tr]), widths, signals)
    fitted = fit_network(history_inputs(tr, spec), targets_of(tr, "fast"),
                         history_inputs(va, spec), targets_of(va, "fast"), config,
                         progress=progress, label=config.model_name)
    module = step_module(fitted, spec)
    sw = spec.state_width
    data_bytes = export_bytes(module, sw)
    diff = 0.0
    preds = []
    for t in te:
        got = ort_sequence(data_bytes, t.inputs, sw)
        diff = max(diff, float(np.max(np.abs(got - torch_sequence(module, t.inputs, sw)))))
        preds.append(got)
    if not diff <= MAX_EXPORT_DIFF_MM:
        raise RuntimeError(f"ONNX Runtime differs from PyTorch by {diff:.3g} mm step by step "
                           f"on the test trials (limit {MAX_EXPORT_DIFF_MM} mm); nothing written")
    errors = error_table([t.name for t in te], [t.section for t in te], [t.rows for t in te],
                         [p for t in te for p in (t.phase or ("?",) * t.rows)],
                         targets_of(te, "fast"), np.concatenate(preds), full=False)
    test = table(errors)
    width = config.resolved_width
    params = parameter_count(fitted.net)
    sidecar: dict[str, Any] = {
        "variant": "fast",
        **sidecar_io("fast"),
        "state": {"input": STATE_IN, "output": STATE_OUT, "width": sw,
                  "initial": "zeros (no history: the graph starts it at the first sample)",
                  "holds": ["started (0 or 1)"] + [f"p: {n}" for n in feature_names(spec)],
                  "update": "per sample in the daemon (rate-independent play operators; "
                            "trained over rows)",
                  "reset": "on activation, on a gap in seq longer than 4 samples, and on a "
                           "rig reconnect (cdmsense.estimator.state)"},
        "history": spec.as_dict(),
        "normalisation": fitted.norm.as_dict() | {
            "input": "z = ([x, features] - input_mean) @ input_whitening (ZCA, training split)"},
        "architecture": {
            "type": "history-aware residual MLP: play-operator features + the fast network",
            "width": width, "blocks": 2,
            "layers": f"Linear({4 + spec.n_features}→{width}), ReLU, 2 × ResidualBlock({width}), "
                      f"Linear({width}→2)",
            "parameters": params, "weights_bytes_fp32": 4 * params, "precision": "fp32",
        },
        "dataset": dataset.describe(),
        "split": split.as_dict(),
        "training": {**{k: v for k, v in asdict(config).items() if k not in ("name", "int8")},
                     "epochs_run": fitted.history.epoch[-1] if fitted.history.epoch else 0,
                     "best_epoch": fitted.best_epoch, "best_val_loss": fitted.best_val,
                     "rows": "each trial's rows in order; features computed within the trial",
                     "seconds": round(time.perf_counter() - t0, 1)},
        "metrics": {"test": test, "export_max_abs_diff_mm": diff,
                    "export_limit_mm": MAX_EXPORT_DIFF_MM,
                    "export_check": "ONNX Runtime step by step vs torch on every test trial"},
        "software": {"cdmsense": __version__, "torch": torch.__version__,
                     "python": platform.python_version(), "opset": OPSET},
        "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    path = write_model(Path(out_dir), config.model_name, data_bytes, sidecar)
    write_figures(path, fitted, te)
    return path, sidecar, module


def write_figures(path: Path, fitted: Fitted, test: list[Trial]) -> list[Path]:
    """Fig. 6 (training), 7 (scans) and, when the test trials allow it, 8 (shapes) beside the
    model, as for the stateless ones; the ONNX model fed each test trial row by row."""
    from cdmsense.training.plots import plot_training

    name = path.stem
    out = [plot_training(fitted.history, path.with_name(f"{name}.fig6.png"),
                         f"{name} (width {fitted.net.width}, history)", fitted.best_epoch)]
    return out + figures_on_test_trials(
        path, test, f"{name} on its test trials ({len(test)}), fed row by row")


def figures_on_test_trials(path: Path, test: list[Trial], title: str) -> list[Path]:
    """Fig. 7 (scans) and, when the test trials allow it, 8 (shapes) of the history model at
    ``path``, fed each test trial row by row as the daemon feeds it."""
    from cdmsense.estimator.state import HistoryOnnxModel
    from cdmsense.training.evaluate import figure_data
    from cdmsense.training.plots import plot_scans, plot_shapes

    scans, shapes = figure_data(test, "fast", HistoryOnnxModel(path).predict_sequence)
    out = []
    if scans:
        out.append(plot_scans(scans, path.with_name(f"{path.stem}.fig7.png"), title))
    if shapes:
        out.append(plot_shapes(shapes, path.with_name(f"{path.stem}.fig8.png"), title))
    return out


def split_of(sidecar: dict[str, Any]) -> Split:
    return Split.from_dict(sidecar["split"])


def main(argv: list[str] | None = None) -> int:
    parser, b = build_parser(__doc__.splitlines()[0], "train and export the history model",
                             epochs=HISTORY_CONFIG.epochs)
    add_quiet(b, "no progress bar")
    args = parser.parse_args(argv)
    if torch_missing():
        return 2
    cfg = replace(HISTORY_CONFIG, seed=args.seed, epochs=args.epochs)
    path, sc, _ = train_history(args.data, args.out, cfg, progress=not args.quiet)
    test = sc["metrics"]["test"]
    print(f"{path}: test trials {test['n_trials']}, total mean error "
          f"{test['total_mean_mm']:.3f} mm, trained in {sc['training']['seconds']} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
