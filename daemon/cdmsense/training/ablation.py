"""Which inputs carry the shape: input subsets, their polynomial fits, the geometric baseline.

The ablation asks what each sensor contributes, on the same split as the model:

* ``all``: ``(R_L, R_R, E_L, E_R)``, the paper's inputs;
* ``encoders``: ``(E_L, E_R)``, no flex sensor at all;
* ``rfs_section``: ``(R_L, R_R)`` and the section the sensors were put at (its nominal depth),
  no encoder at all;
* ``rfs_mean_position``: ``(R_L, R_R, (E_L + E_R)/2)``: the RFS with the racks' mean position,
  without the encoders' difference (which carries the bend);

each fitted the same way on the model's training trials: a ridge polynomial of degree 3 per
section (the section is known for every trial, so the fit never has to find it), and, when a
model's build trained them, the model's own network recipe on the same inputs
(:mod:`cdmsense.training.train`). Beside them, the **zero-training geometric baseline**: the
bend at the sensor tip from the encoders' difference over the channel offset,
``Θ = (E_R − E_L) / (2 · 7.5 mm)``, and a constant curvature from the base to the joint, so the
joint sits at ``(s sin Θ / Θ, s (1 − cos Θ) / Θ)`` with ``s`` its arc length. No data, no fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cdmsense import geometry
from cdmsense.config import DEFAULT_SECTION_DEPTHS_MM
from cdmsense.training.baselines import (
    Baseline,
    baseline_from_dict,
    baseline_to_dict,
    fit_baseline,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SUBSETS: dict[str, str] = {
    "all": "R_L, R_R, E_L, E_R (the paper's inputs)",
    "encoders": "E_L, E_R only (no flex sensor)",
    "rfs_section": "R_L, R_R and the section (no encoder)",
    "rfs_mean_position": "R_L, R_R, (E_L + E_R)/2 (no encoder difference)",
}
NOMINAL_CHANNEL_OFFSET_MM = geometry.CHANNEL_OFFSET_MM
POLY_DEGREE = 3
POLY_RIDGE = 1e-2


def features(x: FloatArray, sections: IntArray, subset: str) -> FloatArray:
    """The inputs a subset keeps, from the four raw inputs and each row's section."""
    rl, rr, el, er = np.asarray(x, dtype=np.float64).T
    if subset == "all":
        return np.asarray(x, dtype=np.float64)
    if subset == "encoders":
        return np.stack([el, er], axis=1)
    if subset == "rfs_section":
        depth = np.asarray(DEFAULT_SECTION_DEPTHS_MM, dtype=np.float64)[sections - 1]
        return np.stack([rl, rr, depth], axis=1)
    if subset == "rfs_mean_position":
        return np.stack([rl, rr, 0.5 * (el + er)], axis=1)
    raise ValueError(f"unknown input subset {subset!r}: {', '.join(SUBSETS)}")


@dataclass(frozen=True, slots=True)
class SectionPolynomial:
    """One ridge polynomial per section on a subset of the inputs."""

    subset: str
    fits: dict[int, Baseline]

    @property
    def name(self) -> str:
        return f"polynomial per section (deg {POLY_DEGREE}), {SUBSETS[self.subset]}"

    def predict(self, x: FloatArray, sections: IntArray) -> FloatArray:
        f = _section_free(features(x, sections, self.subset), self.subset)
        outs = None
        for k, fit in self.fits.items():
            rows = sections == k
            if not rows.any():
                continue
            p = fit.predict(f[rows])
            if outs is None:
                outs = np.full((len(x), p.shape[1]), np.nan)
            outs[rows] = p
        if outs is None:
            return np.full((len(x), 2), np.nan)
        return outs

    def as_dict(self) -> dict[str, object]:
        return {"kind": "section_polynomial", "subset": self.subset,
                "fits": {str(k): baseline_to_dict(b) for k, b in self.fits.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> SectionPolynomial:
        fits = d["fits"]
        assert isinstance(fits, dict)
        return cls(str(d["subset"]), {int(k): baseline_from_dict(v) for k, v in fits.items()})


def _section_free(f: FloatArray, subset: str) -> FloatArray:
    # Within one section the nominal depth is a constant: drop it from the per-section fit.
    return f[:, :2] if subset == "rfs_section" else f


def fit_section_polynomial(x: FloatArray, y: FloatArray, sections: IntArray,
                           subset: str) -> SectionPolynomial:
    f = _section_free(features(x, sections, subset), subset)
    fits = {}
    for k in sorted({int(s) for s in sections}):
        rows = sections == k
        fits[k] = fit_baseline(f[rows], y[rows], POLY_DEGREE, ridge=POLY_RIDGE,
                               name=f"section {k}")
    return SectionPolynomial(subset, fits)


def fit_ablation(x: FloatArray, y: FloatArray, sections: IntArray,
                 subsets: Sequence[str] = tuple(SUBSETS)) -> list[SectionPolynomial]:
    return [fit_section_polynomial(x, y, sections, s) for s in subsets]


def marker_arcs_mm() -> FloatArray:
    """Nominal arc length of joints 1..5 (mid-notch of notches 5, 10, .., 25 of 26)."""
    return (np.array(geometry.MARKER_NOTCHES, dtype=np.float64) - 0.5) * geometry.NOTCH_PITCH_MM


def geometric_predict(x: FloatArray, sections: IntArray, full: bool = False,
                      offset_mm: float = NOMINAL_CHANNEL_OFFSET_MM) -> FloatArray:
    """The zero-training baseline: constant curvature up to each joint, bend from ΔE."""
    x = np.asarray(x, dtype=np.float64)
    theta_tip = (x[:, 3] - x[:, 2]) / (2.0 * offset_mm)
    arcs = marker_arcs_mm()
    depth = arcs[sections - 1]

    def at(s: FloatArray, theta: FloatArray) -> FloatArray:
        t = np.where(np.abs(theta) < 1e-9, 1e-9, theta)
        return np.stack([s * np.sin(t) / t, s * (1.0 - np.cos(t)) / t], axis=-1)

    if not full:
        return at(depth, theta_tip)
    # All five joints from one reading: the same constant curvature along the whole body.
    kappa = theta_tip / depth
    pts = [at(np.full(len(x), s), kappa * s) for s in arcs]
    return np.concatenate(pts, axis=1)
