"""Scan fusion: readings of both sensors at many depths -> the curvature profile -> the whole shape.

Physics (paper §II, the twin's ``sim/rfs.py`` and ``sim/encoders.py``): a flex sensor's
resistance rises with the bend *toward its own side* of the part of it inside the body. With the
sensor tip at arc length ``d`` (its active length, 95 mm, covers the body from the base up to
``d``) the left sensor reads ``Θ⁺(d)``, the positive bend accumulated from the base to ``d``, and
the right one ``Θ⁻(d)``, the negative bend; the bend angle is ``Θ(d) = Θ⁺(d) − Θ⁻(d)``. So one
reading cannot tell a C from an S, but readings at many depths can: sweeping ``d`` gives
``Θ⁺`` and ``Θ⁻`` along the body, whose increments are the curvature profile, whose integral is
the shape. A rack driven closed-loop on its encoder to a reading ``E`` sits at ``d = E + σ·o·Θ(d)``
(σ = +1 left, −1 right, ``o`` the channel's offset from the neutral axis): the channel up to the
tip changes length by ``−σ·o·Θ`` (issue 15's physics note), so the two tips part as the body bends.

The state is notch-wise: the positive and the negative bend of each of the 26 notches (rad, both
≥ 0). :class:`CurvatureFilter` is a Kalman filter over it: a smooth prior (a squared-exponential
covariance along the body: neighbouring notches bend alike), a random-walk prediction that opens
the covariance when the tendon moves (the shape changes), and a scalar update per reading
(each a linear functional of the state: the sum of the covered notches' bends), projected back
onto bends ≥ 0. Between sweeps the last fused profile carries the shape. Pure numpy.

:class:`ReadingModel` turns one sensor's reading into its estimate of ``Θ⁺`` or ``Θ⁻``: the
resistance change against the same sweep's shallowest reading (nothing of the sensor inside the
body then: that takes out the unit's flat resistance, its placement offset and its drift), through
a small polynomial fitted on scan trials with the camera (``cdmsense.training.scan_fusion``).
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from cdmsense.geometry import (
    CDM_LENGTH_MM,
    CDM_NOTCHES,
    CHANNEL_OFFSET_MM,
    MARKER_NOTCHES,
    RFS_ACTIVE_LENGTH_MM,
    marker_depth_mm,
)
from cdmsense.shape.fusion_intervals import ScanIntervals, uneven_bend_rad

FloatArray = npt.NDArray[np.float64]
Side = Literal["L", "R"]
SIDE_SIGN: dict[Side, float] = {"L": 1.0, "R": -1.0}
MARKER_ARCS_MM: tuple[float, ...] = tuple(marker_depth_mm(n) for n in MARKER_NOTCHES)
READING_MODEL_FORMAT = "cdmsense-scan-reading-model/1"
NIS_WINDOW = 24  # updates (two a stop): about a sweep one way


@dataclass(frozen=True, slots=True)
class FusionGeometry:
    """The body the profile lives on (the rig's geometry by default)."""

    length_mm: float = CDM_LENGTH_MM
    notches: int = CDM_NOTCHES
    active_length_mm: float = RFS_ACTIVE_LENGTH_MM
    channel_offset_mm: float = CHANNEL_OFFSET_MM
    marker_arcs_mm: tuple[float, ...] = MARKER_ARCS_MM

    @property
    def pitch_mm(self) -> float:
        return self.length_mm / self.notches

    def coverage(self, tip_mm: float, start_mm: float | None = None) -> FloatArray:
        """Share of each notch under a sensor's active length with its tip at ``tip_mm``
        (from ``start_mm`` instead, when given: 0 is the whole body up to the tip)."""
        end = min(max(tip_mm, 0.0), self.length_mm)
        start = max(0.0, tip_mm - self.active_length_mm) if start_mm is None else start_mm
        lo = np.arange(self.notches, dtype=np.float64) * self.pitch_mm
        inside = np.minimum(end, lo + self.pitch_mm) - np.maximum(start, lo)
        return np.asarray(np.clip(inside / self.pitch_mm, 0.0, 1.0), dtype=np.float64)


def angle_at(notch_rad: FloatArray, arc_mm: float, geometry: FusionGeometry) -> float:
    """``Θ(s)``: the bend accumulated from the base to ``arc_mm`` (partial notches by share)."""
    return float(geometry.coverage(arc_mm, 0.0) @ notch_rad) if arc_mm > 0 else 0.0


def points_at(notch_rad: FloatArray, arcs_mm: Sequence[float],
              geometry: FusionGeometry) -> FloatArray:
    """Centreline points ``(N, 2)`` at ``arcs_mm``, each notch a circular arc (tool frame: the
    base at the origin heading along +x), the integral of the curvature profile."""
    theta = np.asarray(notch_rad, dtype=np.float64)
    n, pitch = len(theta), geometry.pitch_mm
    heading0 = np.concatenate(([0.0], np.cumsum(theta)[:-1]))
    chord = pitch * np.sinc(theta / 2.0 / np.pi)
    mid = heading0 + theta / 2.0
    starts = np.zeros((n + 1, 2))
    starts[1:, 0] = np.cumsum(chord * np.cos(mid))
    starts[1:, 1] = np.cumsum(chord * np.sin(mid))
    s = np.clip(np.asarray(arcs_mm, dtype=np.float64), 0.0, geometry.length_mm)
    idx = np.minimum((s / pitch).astype(np.int64), n - 1)
    frac = (s - idx * pitch) / pitch
    part = theta[idx] * frac
    c = frac * pitch * np.sinc(part / 2.0 / np.pi)
    h = heading0[idx] + part / 2.0
    out = starts[idx].copy()
    out[:, 0] += c * np.cos(h)
    out[:, 1] += c * np.sin(h)
    return out


def tip_depth_mm(encoder_mm: float, side: Side, notch_rad: FloatArray,
                 geometry: FusionGeometry, iterations: int = 4) -> float:
    """Where a sensor tip sits when its encoder reads ``encoder_mm``: ``d = E + σ·o·Θ(d)``."""
    d = encoder_mm
    for _ in range(iterations):
        d = encoder_mm + SIDE_SIGN[side] * geometry.channel_offset_mm * angle_at(
            notch_rad, d, geometry)
    return min(max(d, 0.0), geometry.length_mm)


@dataclass(frozen=True, slots=True)
class FilterTuning:
    """The filter's prior and noise, in the units of the state (rad per notch)."""

    prior_sd_rad: float = 0.08  # a notch's bend before any reading (full range: ~0.06 each)
    length_scale_mm: float = 15.0  # how far along the body bends are alike
    change_sd_rad: float = 0.08  # the shape's change per full-range tendon move
    drift_sd_rad_per_s: float = 0.002  # the shape's slow change while held (creep, friction)
    jitter: float = 1e-6


class CurvatureFilter:
    """A Kalman filter over the notch-wise positive and negative bend (see the module)."""

    def __init__(self, geometry: FusionGeometry | None = None,
                 tuning: FilterTuning | None = None) -> None:
        self.geometry = geometry or FusionGeometry()
        self.tuning = tuning or FilterTuning()
        n = self.geometry.notches
        centres = (np.arange(n) + 0.5) * self.geometry.pitch_mm
        gap = centres[:, None] - centres[None, :]
        # The smooth shape of a bend: a squared-exponential correlation along the body.
        corr = np.exp(-0.5 * (gap / self.tuning.length_scale_mm) ** 2)
        self._corr = np.zeros((2 * n, 2 * n))
        self._corr[:n, :n] = corr
        self._corr[n:, n:] = corr
        self.readings = 0
        self.reset()

    def reset(self) -> None:
        """Forget everything: the prior (straight, uncertain)."""
        n = self.geometry.notches
        self.x = np.zeros(2 * n)
        self.P = self.tuning.prior_sd_rad ** 2 * self._corr + self.tuning.jitter * np.eye(2 * n)
        self.readings = 0
        # The latest updates' normalised innovations squared (innovation² / its predicted
        # variance): the filter's consistency, a diagnostic (docs/training.md, scan intervals).
        self.recent_nis: deque[float] = deque(maxlen=NIS_WINDOW)

    def predict(self, *, dt_s: float = 0.0, drive_change: float = 0.0) -> None:
        """The shape may have changed: ``drive_change`` the tendon's move since the last call
        (a share of its full range), ``dt_s`` the time held."""
        t = self.tuning
        var = (t.change_sd_rad * drive_change) ** 2 + t.drift_sd_rad_per_s ** 2 * max(dt_s, 0.0)
        if var > 0:
            self.P = self.P + var * self._corr
            # Never more uncertain than knowing nothing.
            cap = t.prior_sd_rad ** 2 * 4
            if float(np.max(np.diag(self.P))) > cap:
                self.P *= cap / float(np.max(np.diag(self.P)))

    def update(self, side: Side, encoder_mm: float, own_bend_rad: float, var_rad2: float) -> None:
        """One sensor's estimate of the bend toward its own side from the base to its tip
        (``Θ⁺`` for the left sensor, ``Θ⁻`` for the right one), its encoder at ``encoder_mm``."""
        if not (math.isfinite(own_bend_rad) and math.isfinite(encoder_mm)) or var_rad2 <= 0:
            return
        n = self.geometry.notches
        d = tip_depth_mm(encoder_mm, side, self.notch_rad(), self.geometry)
        h = np.zeros(2 * n)
        cover = self.geometry.coverage(d)
        if side == "L":
            h[:n] = cover
        else:
            h[n:] = cover
        if not h.any():
            return
        ph = self.P @ h
        s = float(h @ ph) + var_rad2
        gain = ph / s
        innovation = own_bend_rad - float(h @ self.x)
        self.recent_nis.append(innovation * innovation / s)
        self.x = np.clip(self.x + gain * innovation, 0.0, None)
        self.P = self.P - np.outer(gain, ph)
        self.P = 0.5 * (self.P + self.P.T)
        self.readings += 1

    # --- the profile and the shape -------------------------------------------------------------

    def notch_rad(self) -> FloatArray:
        """Signed bend of each notch, base first (rad): positive minus negative part."""
        n = self.geometry.notches
        return np.asarray(self.x[:n] - self.x[n:], dtype=np.float64)

    def notch_sd_rad(self) -> FloatArray:
        """The filter's standard deviation of each notch's signed bend (rad)."""
        n = self.geometry.notches
        p = self.P
        var = np.diag(p)[:n] + np.diag(p)[n:] - 2 * np.diag(p[:n, n:])
        return np.asarray(np.sqrt(np.clip(var, 0.0, None)), dtype=np.float64)

    def uneven_bend_rad(self) -> float:
        """The fused profile's departure from an even bend (rad,
        :func:`~cdmsense.shape.fusion_intervals.uneven_bend_rad`)."""
        return uneven_bend_rad(self.notch_rad())

    def curvature_per_mm(self) -> FloatArray:
        """The curvature profile κ(s) along the body, per notch (rad/mm)."""
        return self.notch_rad() / self.geometry.pitch_mm

    def joints_mm(self) -> FloatArray:
        """The five marker joints ``(5, 2)`` of the fused shape, tool frame, mm."""
        return points_at(self.notch_rad(), self.geometry.marker_arcs_mm, self.geometry)

    def joint_sd_mm(self, draws: int = 0) -> FloatArray:
        """Each joint's position SD, mm, propagated linearly from the notch covariance (how far
        a joint moves per notch bend times that bend's uncertainty)."""
        theta = self.notch_rad()
        base = self.joints_mm()
        n = self.geometry.notches
        jac = np.zeros((len(base) * 2, n))
        eps = 1e-4
        for i in range(n):
            bumped = theta.copy()
            bumped[i] += eps
            jac[:, i] = ((points_at(bumped, self.geometry.marker_arcs_mm, self.geometry) - base)
                         / eps).ravel()
        p = self.P
        cov_theta = p[:n, :n] + p[n:, n:] - p[:n, n:] - p[n:, :n]
        cov = jac @ cov_theta @ jac.T
        var = np.diag(cov).reshape(-1, 2).sum(axis=1)
        return np.asarray(np.sqrt(np.clip(var, 0.0, None)), dtype=np.float64)


# --- one reading -> its own-side bend -----------------------------------------------------------


def reading_features(own: float, other: float) -> FloatArray:
    """The polynomial features of one sensor's relative change (own) and the other's."""
    return np.array([own, own * own, own ** 3, other], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class ReadingModel:
    """Per side: own-side bend (rad) = weights · features(relative ADC change, the other's)."""

    weights: dict[str, list[float]]
    var_rad2: dict[str, float]
    baseline_depth_mm: float = 1.5  # readings this shallow (or less) are a sweep's baseline
    trained_on: dict[str, object] = field(default_factory=dict)
    # The scan joints' 90 % intervals (issue 15): joint k's radius is ``scale_k`` (per phase)
    # times the filter's SD of that joint (:meth:`CurvatureFilter.joint_sd_mm`), inflated by the
    # fused profile's uneven bend (cdmsense.shape.fusion_intervals), the scales calibrated
    # split-conformal on held-out scan trials (cdmsense.training.scan_intervals). None: no
    # calibrated interval (an older reading model file).
    intervals: dict[str, object] | None = None

    def r90_scale(self) -> list[float] | None:
        """The five per-joint factors from the filter's joint SD to a 90 % radius, or None."""
        raw = (self.intervals or {}).get("scale")
        if not isinstance(raw, list) or len(raw) != len(MARKER_ARCS_MM):
            return None
        out = [float(v) for v in raw]
        return out if all(math.isfinite(v) and v > 0 for v in out) else None

    def scan_intervals(self) -> ScanIntervals | None:
        """The calibrated scan intervals (None: none, or a broken block)."""
        block = self.intervals
        return ScanIntervals.parse(block if isinstance(block, dict) else None)

    def own_bend(self, side: Side, own_rel: float, other_rel: float) -> float:
        w = np.asarray(self.weights[side], dtype=np.float64)
        return max(0.0, float(w @ reading_features(own_rel, other_rel)))

    def save(self, path: Path) -> None:
        data = {"format": READING_MODEL_FORMAT, **asdict(self)}
        path.write_text(json.dumps(data, indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> ReadingModel:
        data = json.loads(path.read_text())
        if data.get("format") != READING_MODEL_FORMAT:
            raise ValueError(f"{path}: not a scan reading model ({READING_MODEL_FORMAT})")
        return cls(weights={k: [float(v) for v in w] for k, w in data["weights"].items()},
                   var_rad2={k: float(v) for k, v in data["var_rad2"].items()},
                   baseline_depth_mm=float(data["baseline_depth_mm"]),
                   trained_on=dict(data.get("trained_on", {})),
                   intervals=data.get("intervals"))


class ScanFusion:
    """Readings in (a rig sample or a trial row), the fused whole shape out.

    Keeps each sensor's baseline (its reading at the shallowest depth of the latest sweep) and
    feeds the filter; the tendon's motion (actuator steps) opens the filter's covariance.
    """

    def __init__(self, model: ReadingModel, *, max_steps: int,
                 geometry: FusionGeometry | None = None, tuning: FilterTuning | None = None
                 ) -> None:
        self.model = model
        self.max_steps = max_steps
        self.filter = CurvatureFilter(geometry, tuning)
        self._baseline: dict[Side, float] | None = None
        self._drive: float | None = None
        self._t_s: float | None = None
        # The deepest tip reading (encoder, mm) since the bend last changed: whether the sweep
        # has read the whole body at this bend (the intervals' phase).
        self.deepest_mm = 0.0

    def reset(self) -> None:
        self.filter.reset()
        self._baseline = None
        self._drive = None
        self._t_s = None
        self.deepest_mm = 0.0

    def observe(self, *, t_s: float, rl: float, rr: float, el_mm: float, er_mm: float,
                ma: int, mb: int) -> bool:
        """Take one reading (ADC values, encoders in mm, actuator steps); False while it has no
        baseline yet (the sensors have not been at the shallowest depth)."""
        drive = (ma - mb) / self.max_steps
        change = 0.0 if self._drive is None else abs(drive - self._drive)
        dt = 0.0 if self._t_s is None else max(0.0, t_s - self._t_s)
        self._drive, self._t_s = drive, t_s
        if change * self.max_steps >= 0.5:  # a step or more: a new bend, not read yet
            self.deepest_mm = 0.0
        if math.isfinite(el_mm) and math.isfinite(er_mm):
            self.deepest_mm = max(self.deepest_mm, el_mm, er_mm)
        self.filter.predict(dt_s=dt, drive_change=change)
        if max(el_mm, er_mm) <= self.model.baseline_depth_mm:
            self._baseline = {"L": rl, "R": rr}
        if self._baseline is None or self._baseline["L"] <= 0 or self._baseline["R"] <= 0:
            return False
        rel_l = rl / self._baseline["L"] - 1.0
        rel_r = rr / self._baseline["R"] - 1.0
        m = self.model
        self.filter.update("L", el_mm, m.own_bend("L", rel_l, rel_r), m.var_rad2["L"])
        self.filter.update("R", er_mm, m.own_bend("R", rel_r, rel_l), m.var_rad2["R"])
        return True

    def joints_mm(self) -> FloatArray:
        return self.filter.joints_mm()

    def r90_mm(self) -> FloatArray | None:
        """Each joint's calibrated 90 % radius now (mm): the model's per-joint scale (per
        phase: before or after the sweep has read the whole body at this bend) times the
        filter's joint SD, inflated by the fused profile's uneven bend
        (:meth:`~cdmsense.shape.fusion_intervals.ScanIntervals.radius_mm`); None without a
        calibration."""
        intervals = self.model.scan_intervals()
        if intervals is None:
            return None
        return intervals.radius_mm(self.filter.joint_sd_mm(), self.filter.uneven_bend_rad(),
                                   self.deepest_mm)
