"""The paper's figures as PNG: Fig. 6 (training curves), Fig. 7 (scans), Fig. 8 (shapes)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.shape import smooth_curve

FloatArray = npt.NDArray[np.float64]
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_training(history: Any, out: Path, title: str, best_epoch: int) -> Path:
    """Fig. 6: (a) training and validation loss, (b) R², against the epoch."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.semilogy(history.epoch, history.train_loss, label="training")
    a.semilogy(history.epoch, history.val_loss, label="validation")
    a.axvline(best_epoch, color="grey", ls=":", label=f"best epoch {best_epoch}")
    a.set(xlabel="epoch", ylabel="MSE (normalised outputs)", title="(a) loss")
    a.legend()
    b.plot(history.epoch, history.train_r2, label="training")
    b.plot(history.epoch, history.val_r2, label="validation")
    b.set(xlabel="epoch", ylabel="R²", title="(b) R²")
    lo = min(min(history.val_r2[len(history.val_r2) // 5:] or [0.99]), 0.998)
    b.set_ylim(max(lo - 0.001, 0.9), 1.0005)
    b.axhline(0.998, color="grey", ls=":", label="paper 0.998")
    b.legend()
    fig.suptitle(f"Fig. 6 — {title}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_scans(scans: Sequence[dict[str, Any]], out: Path, title: str) -> Path:
    """Fig. 7: each section's joint over the ±90° scan, camera (line) vs prediction (dots).

    ``scans``: per section ``{"section", "truth" (n, 2), "pred" (n, 2), "drive" (n,),
    "drive_label"}``.
    """
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.6))
    for s in scans:
        c = COLOURS[(s["section"] - 1) % 5]
        t, p = s["truth"], s["pred"]
        a.plot(t[:, 0], t[:, 1], "-", color=c, lw=1.2, label=f"joint {s['section']} camera")
        a.plot(p[:, 0], p[:, 1], ".", color=c, ms=2.5, alpha=0.6)
        b.plot(s["drive"], t[:, 1], "-", color=c, lw=1.2, label=f"joint {s['section']}")
        b.plot(s["drive"], p[:, 1], ".", color=c, ms=2.5, alpha=0.6)
    a.plot([0], [0], "ks", ms=5, label="base")
    a.set(xlabel="x (mm)", ylabel="y (mm)", title="(a) joint positions, tool frame",
          aspect="equal")
    a.legend(fontsize=7, loc="best")
    b.set(xlabel=scans[0]["drive_label"] if scans else "", ylabel="y (mm)",
          title="(b) y over the scan (line camera, dots model)")
    b.legend(fontsize=7)
    fig.suptitle(f"Fig. 7 — {title}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_shapes(shapes: Sequence[dict[str, Any]], out: Path, title: str) -> Path:
    """Fig. 8: reconstructed shapes (model) against the camera's, at a few poses.

    ``shapes``: ``{"label", "truth" (5, 2), "pred" (5, 2)}``.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 6))
    for i, s in enumerate(shapes):
        c = plt.cm.viridis(i / max(1, len(shapes) - 1))
        truth = np.asarray(s["truth"])
        pred = np.asarray(s["pred"])
        ct = smooth_curve(truth)
        cp = smooth_curve(pred)
        ax.plot(ct[:, 0], ct[:, 1], "-", color=c, lw=2.5, alpha=0.35)
        ax.plot(truth[:, 0], truth[:, 1], "o", color=c, mfc="none", ms=7)
        ax.plot(cp[:, 0], cp[:, 1], "--", color=c, lw=1.2)
        ax.plot(pred[:, 0], pred[:, 1], "x", color=c, ms=6, label=s["label"])
    ax.plot([0], [0], "ks", ms=6)
    ax.set(xlabel="x (mm)", ylabel="y (mm)", aspect="equal",
           title="camera: thick line and circles; model: dashed line and crosses")
    ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Fig. 8 — {title}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_tradeoff(rows: Sequence[dict[str, Any]], out: Path) -> Path:
    """Accuracy against latency for the variants tried (docs/training.md)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for r in rows:
        ax.errorbar(r["p50_us"], r["total_mean_mm"], fmt="o")
        ax.annotate(r["name"], (r["p50_us"], r["total_mean_mm"]), textcoords="offset points",
                    xytext=(5, 4), fontsize=8)
    ax.set_xscale("log")
    ax.set(xlabel="p50 latency per estimate, one thread (µs)",
           ylabel="total mean joint error, test trials (mm)",
           title="accuracy / latency of the variants")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
