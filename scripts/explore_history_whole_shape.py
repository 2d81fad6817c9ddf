"""Exploration (not shipped): does history help the WHOLE shape on straightening rows?

The history target (docs/training.md, "History-aware") is scored on the joint at the sensors'
section, where the flex sensors carry the branch themselves. The joints away from the sensors
depend on how the tendon's friction spread the bend, which history might tell. This trains a
stateless network and a causal TCN with the same head and recipe (the history model's:
`HISTORY_CONFIG`, TCN dilations 1, 2, 4) on all five joints from the four readings and the
sensors' depth, on a mixed-pattern campaign (a fifth of its trials, drawn with a fixed seed,
for validation), and prints the TCN's change against the stateless network on the fresh
campaign's rows by class, with a 95 % interval by trial bootstrap, per training seed. Every
figure is a property of the digital twin.

    bash scripts/evaluate_history.sh   # builds build/history-eval/{mixed,fresh} first
    OMP_NUM_THREADS=1 .venv/bin/python scripts/explore_history_whole_shape.py \\
        --train build/history-eval/mixed --fresh build/history-eval/fresh --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cdmsense.training.dataset import Trial, load_dataset, targets_of
from cdmsense.training.history import HISTORY_CONFIG
from cdmsense.training.history_eval import row_classes
from cdmsense.training.history_tcn import DILATIONS, windows
from cdmsense.training.network import CalibrationNet, parameter_count
from cdmsense.training.train import fit_normalisation

CLASSES = ("straighten", "bend", "after_reversal", "all")


def columns(t: Trial) -> np.ndarray:
    """The four readings and the sensors' depth (mm), per row."""
    return np.column_stack([t.inputs, np.full(t.rows, t.label_depth_mm)])


class WholeShape(nn.Module):
    """The fast model's head on the current row, with (``tcn``) or without a causal TCN's
    channels over the window beside it."""

    def __init__(self, inputs: int, tcn: bool, channels: int = 32, width: int = 128) -> None:
        super().__init__()
        self.tcn = tcn
        ins = [inputs, *([channels] * (len(DILATIONS) - 1))]
        self.convs = nn.ModuleList(nn.Conv1d(i, channels, kernel_size=2, dilation=d)
                                   for i, d in zip(ins, DILATIONS, strict=True)) if tcn else None
        self.head = CalibrationNet(10, width, inputs=inputs + (channels if tcn else 0))

    def forward(self, z: Any) -> Any:
        if self.convs is None:
            return self.head(z[:, -1, :])
        h = z.transpose(1, 2)
        for conv in self.convs:
            h = torch.relu(conv(h))
        return self.head(torch.cat([z[:, -1, :], h[:, :, -1]], dim=1))


def fit(train: list[Trial], validation: list[Trial], tcn: bool, seed: int, epochs: int
        ) -> tuple[Callable[[Trial], np.ndarray], int]:
    cfg = HISTORY_CONFIG
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    x_tr = np.concatenate([windows(columns(t), inputs=5) for t in train])
    x_va = np.concatenate([windows(columns(t), inputs=5) for t in validation])
    y_tr, y_va = targets_of(train, "full"), targets_of(validation, "full")
    norm = fit_normalisation(x_tr[:, -1, :], y_tr)

    def z_in(w: np.ndarray) -> Any:
        return torch.tensor((w - norm.x_mean) @ norm.x_whiten, dtype=torch.float32)

    def z_out(y: np.ndarray) -> Any:
        return torch.tensor((y - norm.y_mean) / norm.y_scale, dtype=torch.float32)

    net = WholeShape(5, tcn)
    xt, yt, xv, yv = z_in(x_tr), z_out(y_tr), z_in(x_va), z_out(y_va)
    batches = math.ceil(len(xt) / cfg.batch_size)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=epochs * batches)
    best, best_state = math.inf, None
    for _ in range(epochs):
        net.train()
        perm = torch.randperm(len(xt), generator=gen)
        for b in range(batches):
            idx = perm[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            xb = xt[idx] + cfg.input_noise * torch.randn(xt[idx].shape, generator=gen)
            opt.zero_grad(set_to_none=True)
            loss = ((net(xb) - yt[idx]) ** 2).mean()
            loss.backward()
            opt.step()
            sched.step()
        net.eval()
        with torch.no_grad():
            val = float(((net(xv) - yv) ** 2).mean())
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in net.state_dict().items()}
    assert best_state is not None
    net.load_state_dict(best_state)
    net.eval()

    def predict(t: Trial) -> np.ndarray:
        with torch.no_grad():
            out = net(z_in(windows(columns(t), inputs=5))).numpy()
        return np.asarray(out * norm.y_scale + norm.y_mean)

    return predict, parameter_count(net)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=Path, required=True, help="mixed-pattern campaign")
    parser.add_argument("--fresh", type=Path, required=True, help="fresh campaign to score")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds, comma-separated")
    parser.add_argument("--epochs", type=int, default=24, help="epochs per network [24]")
    args = parser.parse_args()
    torch.set_num_threads(1)
    trials = list(load_dataset(args.train).trials)
    held = {trials[i].name for i in np.random.default_rng(0).permutation(len(trials))
            [:max(1, len(trials) // 5)]}
    train = [t for t in trials if t.name not in held]
    validation = [t for t in trials if t.name in held]
    fresh = list(load_dataset(args.fresh).trials)
    classes = [row_classes(t) for t in fresh]
    print(f"{len(train)} training, {len(validation)} validation, {len(fresh)} fresh trials; "
          "mean error over the five joints (mm), TCN change vs stateless [95 % CI by trial]")
    for seed in (int(s) for s in args.seeds.split(",")):
        errors: dict[str, list[np.ndarray]] = {}
        for name, tcn in (("stateless", False), ("tcn", True)):
            predict, n = fit(train, validation, tcn, seed, args.epochs)
            errors[name] = [np.linalg.norm(
                (predict(t) - targets_of([t], "full")).reshape(t.rows, 5, 2), axis=2).mean(axis=1)
                for t in fresh]
            print(f"seed {seed}: {name} has {n} parameters")
        rng = np.random.default_rng(0)
        for cls in CLASSES:
            sums = {k: np.array([e[m[cls]].sum() for e, m in zip(v, classes, strict=True)])
                    for k, v in errors.items()}
            rows = sum(int(m[cls].sum()) for m in classes)
            s, h = sums["stateless"].sum() / rows, sums["tcn"].sum() / rows
            draws = rng.integers(0, len(fresh), (2000, len(fresh)))
            change = sums["tcn"][draws].sum(axis=1) / sums["stateless"][draws].sum(axis=1) - 1
            lo, hi = np.quantile(change, [0.025, 0.975])
            print(f"seed {seed}: {cls:15} stateless {s:.3f}  tcn {h:.3f}  "
                  f"{100 * (h / s - 1):+.1f} % [{100 * lo:+.1f}, {100 * hi:+.1f}]")


if __name__ == "__main__":
    main()
