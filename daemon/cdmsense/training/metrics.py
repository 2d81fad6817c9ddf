"""Table I of the paper (mean and standard error of the joint error per joint, mm) and R².

The joint error of a sample is the Euclidean distance between the estimated and the camera
(x, y) of a joint. For the paper's network (one joint per sample, the one at the sensor's
section) joint k's column covers the samples taken with the sensor at section k; for the
full-shape network it covers joint k of every sample. "Total" pools every error.

The paper calls its spread "standard error" without a formula; its values (0.0688 mm against a
0.238 mm mean at joint 1) are the size of a standard deviation of the errors, not of a standard
error of the mean over ~1600 samples. We report both: ``se_mm`` = SD/√n and ``sd_mm``.

R² is 1 − SS_res/SS_tot per output coordinate (x and y of each output joint), averaged over the
coordinates (scikit-learn's "uniform_average").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

PAPER_TABLE_I: dict[str, Any] = {
    "name": "paper (Table I)",
    "mean_mm": [0.238, 1.07, 1.26, 1.25, 1.43], "total_mean_mm": 0.968,
    "se_mm": [0.0688, 0.414, 0.735, 0.939, 0.793], "total_se_mm": 0.275,
    "r2": 0.998, "latency_ms": 1.16,
}


@dataclass(frozen=True, slots=True)
class JointStats:
    mean_mm: float
    se_mm: float
    sd_mm: float
    max_mm: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return {"mean_mm": self.mean_mm, "se_mm": self.se_mm, "sd_mm": self.sd_mm,
                "max_mm": self.max_mm, "n": self.n}


def _stats(errors: FloatArray) -> JointStats:
    n = int(errors.size)
    if n == 0:
        return JointStats(float("nan"), float("nan"), float("nan"), float("nan"), 0)
    sd = float(errors.std(ddof=1)) if n > 1 else 0.0
    return JointStats(float(errors.mean()), sd / np.sqrt(n), sd, float(errors.max()), n)


def r2_score(truth: FloatArray, pred: FloatArray) -> float:
    """Coefficient of determination, averaged over the output columns."""
    t = truth.reshape(len(truth), -1)
    p = pred.reshape(len(pred), -1)
    ss_res = ((t - p) ** 2).sum(axis=0)
    ss_tot = ((t - t.mean(axis=0)) ** 2).sum(axis=0)
    ok = ss_tot > 0
    return float(np.mean(1.0 - ss_res[ok] / ss_tot[ok])) if ok.any() else float("nan")


def table_i(truth: FloatArray, pred: FloatArray, sections: npt.NDArray[np.int64],
            full: bool) -> dict[str, Any]:
    """Per-joint and total error statistics plus R² (``truth``/``pred`` (n, 2) or (n, 10))."""
    if full:
        t = truth.reshape(-1, 5, 2)
        p = pred.reshape(-1, 5, 2)
        err = np.linalg.norm(t - p, axis=2)  # (n, 5)
        per = [_stats(err[:, k]) for k in range(5)]
        total = _stats(err.ravel())
    else:
        err1 = np.linalg.norm(truth - pred, axis=1)
        per = [_stats(err1[sections == k + 1]) for k in range(5)]
        total = _stats(err1)
    return {
        "joints": [s.as_dict() for s in per],
        "mean_mm": [s.mean_mm for s in per], "se_mm": [s.se_mm for s in per],
        "sd_mm": [s.sd_mm for s in per],
        "total_mean_mm": total.mean_mm, "total_se_mm": total.se_mm,
        "total_sd_mm": total.sd_mm, "total_max_mm": total.max_mm, "n": total.n,
        "r2": r2_score(truth, pred),
    }


def _fmt(v: float | None, digits: int = 3) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return f"{v:.{digits}f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Table I as Markdown: one line of means and one of SE per model, SD too when known."""
    lines = ["| model | | joint 1 | joint 2 | joint 3 | joint 4 | joint 5 | total | R² |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name = r["name"]
        lines.append(f"| {name} | mean (mm) | " + " | ".join(_fmt(v) for v in r["mean_mm"])
                     + f" | {_fmt(r['total_mean_mm'])} | {_fmt(r.get('r2'), 5)} |")
        lines.append("| | SE (mm) | " + " | ".join(_fmt(v, 4) for v in r["se_mm"])
                     + f" | {_fmt(r['total_se_mm'], 4)} | |")
        if "sd_mm" in r:
            lines.append("| | SD (mm) | " + " | ".join(_fmt(v) for v in r["sd_mm"])
                         + f" | {_fmt(r.get('total_sd_mm'))} | |")
    return "\n".join(lines)
