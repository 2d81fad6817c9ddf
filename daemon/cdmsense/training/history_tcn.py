"""A small causal temporal-convolution network over the recent rows (issue 15, item 2).

The learned-history alternative to the play features (:mod:`~cdmsense.training.history`) and
the GRU (:mod:`~cdmsense.training.history_eval`): dilated 1-D convolutions (kernel 2, dilations
1, 2, 4: a receptive field of :data:`WINDOW` = 8 rows, the current one and seven before it) over
the whitened readings, whose last output (:data:`CHANNELS` channels) feeds the fast-size network
beside the current readings. Causal by construction: the convolutions are "valid" over exactly
the receptive field, so the output at a row sees only that row and the seven before it.

Exported for streaming like the play model: the graph takes ``rfs_encoders`` ``[1, 4]`` and
``state_in`` ``[1, 1 + 7·4]`` (a "started" flag and the seven previous readings, oldest first,
raw) and gives ``joints_mm`` and ``state_out`` (the buffer shifted by one: the receptive field
*is* the state). All zeros is "no history": the buffer is filled with the first reading, as the
training windows are padded at each trial's start. One call advances the buffer by one entry:
the model was trained over rows, so it is stepped once per row (a TCN is not rate-independent,
unlike a play operator; see docs/training.md "History-aware"). The daemon keeps the state
only every ``stride_samples`` samples (the sidecar's, :data:`STRIDE_SAMPLES`), so the buffer
spans the time of the rows it was trained on.

``python -m cdmsense.training.history_tcn build --data MIXED --out models`` (part of
``make model``) trains and writes the shipped ``history`` model.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.state import STATE_IN, STATE_OUT
from cdmsense.training import history
from cdmsense.training.dataset import Trial, targets_of
from cdmsense.training.train import History, TrainConfig, fit_normalisation

FloatArray = npt.NDArray[np.float64]

DILATIONS: tuple[int, ...] = (1, 2, 4)
WINDOW = 1 + sum(DILATIONS)  # rows in the receptive field (kernel 2)
CHANNELS = 32
TCN_EPOCHS = 24  # `make model`'s budget (~60 s); the validation loss has flattened by then
# The daemon keeps the buffer every STRIDE_SAMPLES samples: one row of the mixed campaign it
# trains on takes about 1.0 s (10 steps, settling, 10 samples averaged), 20 samples at the
# default 20 Hz. A TCN over rows is not rate-independent: at another pace or rate its buffer
# spans another stretch of motion than in training (docs/training.md "History-aware").
ROW_PERIOD_S = 1.0
DEFAULT_RATE_HZ = 20
STRIDE_SAMPLES = round(ROW_PERIOD_S * DEFAULT_RATE_HZ)
NAME = "history"
OPSET = history.OPSET  # the step graph is exported by history.export_bytes


def state_width(window: int = WINDOW) -> int:
    """The "started" flag and the ``window - 1`` previous readings (4 each)."""
    return 1 + 4 * (window - 1)


def windows(x: FloatArray, window: int = WINDOW, inputs: int = 4) -> FloatArray:
    """One trial's rows ``(n, inputs)`` -> ``(n, window, inputs)``: each row with the
    ``window - 1`` before it, oldest first; the first row repeated before the trial's start (no
    history). ``inputs``: the columns per row (4 readings; fewer for an input ablation)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, inputs)
    if len(x) == 0:
        return np.zeros((0, window, inputs))
    padded = np.concatenate([np.repeat(x[:1], window - 1, axis=0), x])
    idx = np.arange(len(x))[:, None] + np.arange(window)[None, :]
    return np.asarray(padded[idx])


@dataclass(slots=True)
class FittedTcn:
    module: Any  # raw readings [B, WINDOW, 4] -> mm [B, 2]
    parameters: int
    best_epoch: int
    best_val: float
    seconds: float
    history: Any = None  # cdmsense.training.train.History: per-epoch losses (Fig. 6)
    # The columns it was trained on, per trial (None: the four readings); an input ablation's
    # subset (training/history_ablation.py). The streaming export takes the four readings only.
    features: Callable[[Trial], FloatArray] | None = None


def build_tcn(channels: int = CHANNELS, head_width: int = 128,
              dilations: tuple[int, ...] = DILATIONS, inputs: int = 4) -> Any:
    import torch
    from torch import nn

    from cdmsense.training.network import CalibrationNet

    class CausalTcn(nn.Module):
        """Whitened windows ``[B, W, inputs]`` -> the normalised joint ``[B, 2]``."""

        def __init__(self) -> None:
            super().__init__()
            ins = [inputs, *([channels] * (len(dilations) - 1))]
            self.convs = nn.ModuleList(nn.Conv1d(i, channels, kernel_size=2, dilation=d)
                                       for i, d in zip(ins, dilations, strict=True))
            self.head = CalibrationNet(2, head_width, inputs=inputs + channels)

        def forward(self, z: Any) -> Any:
            h = z.transpose(1, 2)
            for conv in self.convs:  # "valid": each layer shortens by its dilation
                h = torch.relu(conv(h))
            return self.head(torch.cat([z[:, -1, :], h[:, :, -1]], dim=1))

    return CausalTcn()


def fit_tcn(train: list[Trial], validation: list[Trial], config: TrainConfig, *,
            epochs: int = TCN_EPOCHS, channels: int = CHANNELS,
            say: Callable[[str], None] | None = None,
            features: Callable[[Trial], FloatArray] | None = None) -> FittedTcn:
    """Adam on the normalised MSE over rows' windows, one-cycle rate, the fast recipe's batch,
    rate and input noise, the best validation epoch kept. ``features``: each trial's columns
    (default its four readings; an input ablation passes a subset)."""
    import torch
    from torch import nn

    from cdmsense.training.network import parameter_count

    t0 = time.perf_counter()
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    cols = features or _readings
    n_in = cols(train[0]).shape[1]
    x_tr = np.concatenate([windows(cols(t), inputs=n_in) for t in train])
    x_va = np.concatenate([windows(cols(t), inputs=n_in) for t in validation])
    y_tr, y_va = targets_of(train, "fast"), targets_of(validation, "fast")
    norm = fit_normalisation(x_tr[:, -1, :], y_tr)

    def z_in(w: FloatArray) -> Any:
        return torch.tensor((w - norm.x_mean) @ norm.x_whiten, dtype=torch.float32)

    def z_out(y: FloatArray) -> Any:
        return torch.tensor((y - norm.y_mean) / norm.y_scale, dtype=torch.float32)

    net = build_tcn(channels, config.resolved_width, inputs=n_in)
    xt, yt, xv, yv = z_in(x_tr), z_out(y_tr), z_in(x_va), z_out(y_va)
    batches = math.ceil(len(xt) / config.batch_size)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr,
                                                total_steps=epochs * batches)
    best, best_epoch, best_state = math.inf, 0, None
    curve = History()
    for epoch in range(1, epochs + 1):
        net.train()
        perm = torch.randperm(len(xt), generator=gen)
        seen = 0.0
        for b in range(batches):
            idx = perm[b * config.batch_size:(b + 1) * config.batch_size]
            xb = xt[idx]
            if config.input_noise:
                xb = xb + config.input_noise * torch.randn(xb.shape, generator=gen)
            opt.zero_grad(set_to_none=True)
            loss = ((net(xb) - yt[idx]) ** 2).mean()
            loss.backward()
            seen += float(loss.detach()) * len(idx)
            curve.lr.append(float(sched.get_last_lr()[0]))
            opt.step()
            sched.step()
        net.eval()
        with torch.no_grad():
            val = float(((net(xv) - yv) ** 2).mean())
        # the outputs are normalised to unit variance per column: R² ≈ 1 - MSE
        curve.epoch.append(epoch)
        curve.train_loss.append(seen / len(xt))
        curve.val_loss.append(val)
        curve.train_r2.append(1.0 - seen / len(xt))
        curve.val_r2.append(1.0 - val)
        if val < best:
            best, best_epoch = val, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if say is not None and epoch % 10 == 0:
            say(f"tcn epoch {epoch}/{epochs}: validation {val:.4f} (best {best:.4f})")
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()

    class Raw(nn.Module):
        """Raw windows in, mm out: the whitening and the output scale inside the graph."""

        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("x_mean", torch.tensor(norm.x_mean, dtype=torch.float32))
            self.register_buffer("x_whiten", torch.tensor(norm.x_whiten, dtype=torch.float32))
            self.register_buffer("y_mean", torch.tensor(norm.y_mean, dtype=torch.float32))
            self.register_buffer("y_scale", torch.tensor(norm.y_scale, dtype=torch.float32))

        def forward(self, w: Any) -> Any:
            x_mean: Any = self.x_mean
            x_whiten: Any = self.x_whiten
            return self.net(torch.matmul(w - x_mean, x_whiten)) * self.y_scale + self.y_mean

    return FittedTcn(Raw().eval(), parameter_count(net), best_epoch, best,
                     round(time.perf_counter() - t0, 1), curve, features)


def _readings(t: Trial) -> FloatArray:
    return t.inputs


def tcn_predict(fitted: FittedTcn) -> Callable[[Trial], FloatArray]:
    """Score a trial's rows in order through the windowed module (no export)."""
    import torch

    cols = fitted.features or _readings

    def predict(t: Trial) -> FloatArray:
        x = cols(t)
        w = windows(x, inputs=x.shape[1])
        with torch.no_grad():
            out = fitted.module(torch.tensor(w, dtype=torch.float32)).numpy()
        return np.asarray(out, dtype=np.float64)

    return predict


def _conv_as_matrix(conv: Any, positions: int) -> tuple[Any, Any]:
    """A kernel-2 "valid" Conv1d over ``positions`` as one dense map on the position-major
    flattening (position, channel): ``(weight [(P-d)·C_out, P·C_in], bias [(P-d)·C_out])``."""
    import torch

    w = conv.weight.detach().double()  # [C_out, C_in, 2]
    c_out, c_in, _ = w.shape
    d = conv.dilation[0]
    out_pos = positions - d
    m = torch.zeros(out_pos * c_out, positions * c_in, dtype=torch.float64)
    for p in range(out_pos):
        rows = slice(p * c_out, (p + 1) * c_out)
        m[rows, p * c_in:(p + 1) * c_in] = w[:, :, 0]
        m[rows, (p + d) * c_in:(p + d + 1) * c_in] = w[:, :, 1]
    return m, conv.bias.detach().double().repeat(out_pos)


def step_module(fitted: FittedTcn, window: int = WINDOW) -> Any:
    """The streaming graph: (reading, buffer) -> (joint, buffer shifted by one).

    The same function as the windowed model, written for a graph with few nodes (each costs
    the daemon ~0.5 µs an estimate): each "valid" convolution over the window is one dense
    layer on the flattened buffer, the input whitening is folded into the first of them and
    into the head's first layer, and the output scale into the last layer. The export check
    (ONNX step by step against the windowed torch model) holds them equal.
    """
    import torch
    from torch import nn

    if fitted.features is not None:
        raise ValueError("the streaming graph takes the four readings: a TCN trained on an "
                         "input subset is for the ablation only, not for export")
    raw = fitted.module
    net = raw.net
    mean = raw.x_mean.detach().double()
    wh_t = raw.x_whiten.detach().double().T  # z = (x - mean) @ Wh: z_col = Wh^T (x - mean)
    layers = []
    positions = window
    for i, conv in enumerate(net.convs):
        m, b = _conv_as_matrix(conv, positions)
        if i == 0:  # fold the whitening of every position
            block_diag: Any = torch.block_diag
            block = block_diag(*([wh_t] * window))
            b = b - m @ block @ mean.repeat(window)
            m = m @ block
        lin = nn.Linear(m.shape[1], m.shape[0])
        with torch.no_grad():
            lin.weight.copy_(m.float())
            lin.bias.copy_(b.float())
        layers.append(lin)
        positions -= conv.dilation[0]
    head = net.head
    wi = head.inp.weight.detach().double()
    wz = wi[:, :4] @ wh_t
    inp = nn.Linear(wi.shape[1], wi.shape[0])
    out = nn.Linear(head.out.in_features, head.out.out_features)
    scale = raw.y_scale.detach().double()
    with torch.no_grad():
        inp.weight.copy_(torch.cat([wz, wi[:, 4:]], dim=1).float())
        inp.bias.copy_((head.inp.bias.double() - wz @ mean).float())
        out.weight.copy_((head.out.weight.double() * scale[:, None]).float())
        out.bias.copy_((head.out.bias.double() * scale + raw.y_mean.double()).float())

    class TcnStep(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.convs = nn.ModuleList(layers)
            self.inp = inp
            self.blocks = head.blocks
            self.out = out
            self.past = window - 1

        def forward(self, x: Any, state: Any) -> tuple[Any, Any]:
            started = state[:, :1]
            past = state[:, 1:]
            # no history: the buffer is the first reading repeated (the training padding)
            past = past + (1.0 - started) * (x.repeat(1, self.past) - past)
            flat = torch.cat([past, x], dim=1)  # the window, oldest first
            h = flat
            for layer in self.convs:
                h = torch.relu(layer(h))
            y = self.out(self.blocks(torch.relu(self.inp(torch.cat([x, h], dim=1)))))
            return y, torch.cat([started.clamp(min=1.0), flat[:, 4:]], dim=1)

    return TcnStep().eval()


def export_bytes(module: Any, width: int) -> bytes:
    """The step graph as ONNX bytes: the same export as the other history models (state in,
    state out, dynamic batch), checked by onnx."""
    return history.export_bytes(module, width)


def ort_sequence(data: bytes, x: FloatArray, width: int) -> FloatArray:
    """The exported graph run one row at a time over one trial, its buffer fed back."""
    return history.ort_sequence(data, x, width)


def write_tcn_model(fitted: FittedTcn, out_dir: Any, name: str, dataset: Any, split: Any,
                    test: list[Trial], *, max_diff_mm: float = 1e-3) -> tuple[Any, dict[str, Any]]:
    """Export the streaming graph, check it step by step against the windowed torch module on
    every test trial (refused above ``max_diff_mm``), and write ``<name>.onnx`` + sidecar."""
    import platform
    from datetime import UTC, datetime
    from pathlib import Path

    import torch

    from cdmsense import __version__
    from cdmsense.training.export import sidecar_io, write_model
    from cdmsense.training.stats import error_table, table

    width = state_width()
    data = export_bytes(step_module(fitted), width)
    predict = tcn_predict(fitted)
    diff, preds = 0.0, []
    for t in test:
        got = ort_sequence(data, t.inputs, width)
        diff = max(diff, float(np.max(np.abs(got - predict(t)))))
        preds.append(got)
    if not diff <= max_diff_mm:
        raise RuntimeError(f"ONNX Runtime step by step differs from the windowed TCN by "
                           f"{diff:.3g} mm (limit {max_diff_mm} mm); nothing written")
    errors = error_table([t.name for t in test], [t.section for t in test],
                         [t.rows for t in test],
                         [p for t in test for p in (t.phase or ("?",) * t.rows)],
                         targets_of(test, "fast"), np.concatenate(preds), full=False)
    sidecar: dict[str, Any] = {
        "variant": "fast",
        **sidecar_io("fast"),
        "state": {"input": STATE_IN, "output": STATE_OUT, "width": width,
                  "initial": "zeros (no history: the buffer starts as the first reading)",
                  "holds": ["started (0 or 1)"] + [f"reading t-{k} ({c})" for k in
                                                   range(WINDOW - 1, 0, -1)
                                                   for c in ("R_L", "R_R", "E_L", "E_R")],
                  "update": "the buffer shifts on every call the daemon keeps: every "
                            f"{STRIDE_SAMPLES} samples (one training row ≈ {ROW_PERIOD_S} s at "
                            f"{DEFAULT_RATE_HZ} Hz); over rows, every row",
                  "stride_samples": STRIDE_SAMPLES,
                  "reset": "on activation, on a gap in seq longer than 4 samples, and on a "
                           "rig reconnect (cdmsense.estimator.state)"},
        "history": {"kind": "tcn", "window_rows": WINDOW, "dilations": list(DILATIONS),
                    "channels": CHANNELS},
        "architecture": {"type": "causal TCN (kernel 2, dilations "
                                  f"{', '.join(map(str, DILATIONS))}) + the fast network",
                         "width": 128, "parameters": fitted.parameters,
                         "weights_bytes_fp32": 4 * fitted.parameters, "precision": "fp32"},
        "dataset": dataset.describe(),
        "split": split.as_dict(),
        "training": {"best_epoch": fitted.best_epoch, "best_val_loss": fitted.best_val,
                     "seconds": fitted.seconds},
        "metrics": {"test": table(errors), "export_max_abs_diff_mm": diff,
                    "export_limit_mm": max_diff_mm,
                    "export_check": "ONNX Runtime step by step vs the windowed torch TCN"},
        "software": {"cdmsense": __version__, "torch": torch.__version__,
                     "python": platform.python_version(), "opset": OPSET},
        "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    return write_model(Path(out_dir), name, data, sidecar), sidecar


def train_tcn_history(data: Any, out_dir: Any, config: TrainConfig, *, name: str = NAME,
                      epochs: int = TCN_EPOCHS, progress: bool = True
                      ) -> tuple[Any, dict[str, Any]]:
    """Split by trial (the config's seed and fractions), train, export, check, write."""
    import sys
    from pathlib import Path

    from cdmsense.training.dataset import Dataset, load_dataset, split_by_trial

    dataset = data if isinstance(data, Dataset) else load_dataset(Path(data))
    split = split_by_trial(dataset.trials, config.seed,
                           validation_fraction=config.validation_fraction,
                           test_fraction=config.test_fraction)
    tr, va, te = (dataset.subset(split.train), dataset.subset(split.validation),
                  dataset.subset(split.test))
    va = va or tr
    te = te or va

    def say(msg: str) -> None:
        print(msg, file=sys.stderr)

    fitted = fit_tcn(tr, va, config, epochs=epochs, say=say if progress else None)
    path, sidecar = write_tcn_model(fitted, out_dir, name, dataset, split, te)
    write_figures(path, te, fitted)
    return path, sidecar


def write_figures(path: Any, test: list[Trial], fitted: FittedTcn | None = None) -> list[Any]:
    """Fig. 6 (training, when ``fitted`` has its curve), 7 (scans) and, when the test trials
    allow it, 8 (shapes) beside the model, the ONNX model fed each test trial row by row."""
    from cdmsense.training.plots import plot_training

    name = path.stem
    out = []
    if fitted is not None and fitted.history is not None and fitted.history.epoch:
        out.append(plot_training(fitted.history, path.with_name(f"{name}.fig6.png"),
                                 f"{name} (TCN, head width 128)", fitted.best_epoch))
    return out + history.figures_on_test_trials(
        path, test, f"{name} (TCN) on its test trials ({len(test)}), fed row by row")


def main(argv: list[str] | None = None) -> int:
    from dataclasses import replace

    from cdmsense.training.history import HISTORY_CONFIG
    from cdmsense.training.history_cli import add_quiet, build_parser, torch_missing

    parser, b = build_parser("train the history model: a causal TCN",
                             "train and export the TCN history model", epochs=TCN_EPOCHS,
                             epochs_help=f"[{TCN_EPOCHS}]")
    b.add_argument("--name", default=NAME, help=f"model name [{NAME}]")
    add_quiet(b)
    args = parser.parse_args(argv)
    if torch_missing():
        return 2
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    cfg = replace(HISTORY_CONFIG, seed=args.seed)
    path, sc = train_tcn_history(args.data, args.out, cfg, name=args.name, epochs=args.epochs,
                                 progress=not args.quiet)
    test = sc["metrics"]["test"]
    print(f"{path}: test trials {test['n_trials']}, total mean error "
          f"{test['total_mean_mm']:.3f} mm, {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
