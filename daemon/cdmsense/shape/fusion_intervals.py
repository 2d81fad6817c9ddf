"""The scan joints' 90 % radii: the filter's joint SDs, made honest across shape families.

The filter's covariance knows the readings, not the shape family: its joint SD ``σ_k`` is the same
for an S against a block as for a tip-loaded C, while the fused S is off by more (the reading
model is fitted on evenly bent C-shapes; its bias grows as the shape leaves that family). Its
consistency does not tell them apart either (the normalised innovations of S-shape and tip-load
scans are alike, docs/training.md). Two things observable at run time do:

* the fused profile's **uneven bend** (:func:`uneven_bend_rad`): how far the profile departs from
  an even C, 0 for one, growing for a bend concentrated at one end and for an S (the halves
  bending opposite ways); the radius grows with it, ``× (1 + uneven / θ₀)``;
* whether the sweep has **read the whole body since the bend last changed** (the filter has seen
  every depth at this bend): rows before and after that differ in how far ``σ_k`` is from the
  error, so each phase gets its own per-joint scale (Mondrian conformal over the phase).

``r90_k = c_k(phase) · σ_k · (1 + uneven / θ₀)``; ``c_k`` split-conformal per phase, ``θ₀`` and
whether to split by phase chosen on the calibration campaigns
(``cdmsense.training.scan_intervals``). A calibration without those keys (an older reading model)
is the covariance alone: ``r90_k = c_k · σ_k``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
N_JOINTS = 5


def uneven_bend_rad(notch_rad: FloatArray) -> float:
    """How far a signed notch profile departs from an even bend (rad):
    ``max(|Θ_base half|, |Θ_tip half|) − |Θ| / 2``, ``Θ`` the whole body's bend. 0 for an evenly
    bent C; half the halves' difference for an uneven C; the halves' mean bend for an S (they
    bend opposite ways, so ``|Θ|`` is small)."""
    theta = np.asarray(notch_rad, dtype=np.float64)
    half = len(theta) // 2
    base, tip = float(theta[:half].sum()), float(theta[half:].sum())
    return max(0.0, max(abs(base), abs(tip)) - 0.5 * abs(base + tip))


def _scale(raw: object) -> tuple[float, ...] | None:
    if not isinstance(raw, list) or len(raw) != N_JOINTS:
        return None
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in raw):
        return None
    out = tuple(float(v) for v in raw)
    return out if all(math.isfinite(v) and v > 0 for v in out) else None


def _positive(raw: object) -> float | None:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        return None
    value = float(raw)
    return value if math.isfinite(value) and value > 0 else None


@dataclass(frozen=True, slots=True)
class ScanIntervals:
    """A reading model's calibrated scan intervals (its ``intervals`` block)."""

    scale: tuple[float, ...]  # per joint; the rows before the whole body is read (or every row)
    scale_whole_body: tuple[float, ...] | None = None  # per joint, once it is read; None: one
    uneven_scale_rad: float | None = None  # θ₀; None: no inflation
    whole_body_depth_mm: float | None = None  # the depth a sweep reaching has read the body

    @classmethod
    def parse(cls, block: Mapping[str, object] | None) -> ScanIntervals | None:
        """A reading model's ``intervals`` block, or None when it has none or a broken scale
        (never raises). The block's ``scale`` is the covariance alone (what a reader from before
        the ``radius`` key streams); its ``radius``, when present and sound, is the calibrated
        rule (its ``scale`` and the optional ``scale_whole_body`` with ``whole_body_depth_mm``,
        ``uneven_scale_rad``); a broken ``radius`` falls back to the covariance alone."""
        if not block:
            return None
        alone = _scale(block.get("scale"))
        if alone is None:
            return None
        rule = block.get("radius")
        if not isinstance(rule, Mapping):
            return cls(alone)
        scale = _scale(rule.get("scale"))
        if scale is None:
            return cls(alone)
        by_phase = _scale(rule.get("scale_whole_body"))
        depth = _positive(rule.get("whole_body_depth_mm"))
        if by_phase is None or depth is None:
            by_phase, depth = None, None
        return cls(scale, by_phase, _positive(rule.get("uneven_scale_rad")), depth)

    def whole_body_read(self, deepest_mm: float) -> bool:
        """Whether a sweep that reached ``deepest_mm`` since the bend changed counts as read."""
        return self.whole_body_depth_mm is not None and deepest_mm >= self.whole_body_depth_mm

    def radius_mm(self, joint_sd_mm: FloatArray, uneven_rad: float, deepest_mm: float
                  ) -> FloatArray:
        """The five 90 % radii (mm) for the filter's joint SDs, the fused profile's uneven bend
        and the deepest reading since the bend last changed (the daemon's and the check's
        one formula)."""
        scale = (self.scale_whole_body if self.scale_whole_body is not None
                 and self.whole_body_read(deepest_mm) else self.scale)
        inflate = (1.0 if self.uneven_scale_rad is None
                   else 1.0 + max(uneven_rad, 0.0) / self.uneven_scale_rad)
        return np.asarray(scale, dtype=np.float64) * np.asarray(joint_sd_mm,
                                                                dtype=np.float64) * inflate


def candidate_radii(scale: Sequence[float], scale_whole_body: Sequence[float] | None,
                    uneven_scale_rad: float | None, whole_body_depth_mm: float | None,
                    sd_mm: FloatArray, uneven_rad: FloatArray, deepest_mm: FloatArray
                    ) -> FloatArray:
    """Every row's radii ``(rows, 5)`` under one calibration (rows of ``sd_mm (rows, 5)``,
    ``uneven_rad (rows,)``, ``deepest_mm (rows,)``), through :meth:`ScanIntervals.radius_mm`."""
    iv = ScanIntervals(tuple(scale), None if scale_whole_body is None else tuple(scale_whole_body),
                       uneven_scale_rad, whole_body_depth_mm)
    return np.array([iv.radius_mm(sd_mm[i], float(uneven_rad[i]), float(deepest_mm[i]))
                     for i in range(len(sd_mm))]).reshape(-1, N_JOINTS)
