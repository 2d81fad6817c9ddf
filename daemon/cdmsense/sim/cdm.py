"""Kinematics of the notched CDM: actuator steps -> notch angles -> planar centreline.

The tendon drive is ``u = (steps_A - steps_B) / max_steps`` in [-1, 1]. Each notch sees the drive
through its own play operator (friction between the tendon and the notch walls): the notch's
effective drive ``v`` stays where it was until ``u`` leaves the band ``[v - r|u|, v + r|u|]``. The
band grows with ``|u|`` because friction grows with tendon tension, so the loop closes at the
straight pose; ``r`` grows toward the tip and shrinks with pretension. A notch's angle is its
share ``w`` of the tip range times ``f(v / (1 - r))`` with ``f(x) = x (1 + c - c|x|)``, so on the
loading branch the tip reaches exactly the full range at ``max_steps`` while the unloading branch
stays more bent. Unequal shares make the curvature grow toward the tip (C-shapes).

Frames: the tool frame has its origin at the CDM base, x along the straight axis, y in the
bending plane toward the side positive (A) bending goes to; millimetres; angles counter-clockwise.
Pure numpy, no asyncio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cdmsense.sim.params import TwinParams

FloatArray = npt.NDArray[np.float64]

POINTS_PER_NOTCH = 4


def drive(steps_a: float, steps_b: float, max_steps: int) -> float:
    """The normalised antagonistic tendon drive in [-1, 1]."""
    return max(-1.0, min(1.0, (steps_a - steps_b) / max_steps))


def play_update(v: FloatArray, u: float, play: FloatArray) -> FloatArray:
    """One step of the per-notch play operator with a load-proportional band."""
    half = play * abs(u)
    return np.clip(v, u - half, u + half)


def shape_function(x: FloatArray, stiffening: float) -> FloatArray:
    """Monotonic odd map of normalised drive to normalised angle, ``f(±1) = ±1``."""
    return x * (1.0 + stiffening - stiffening * np.abs(x))


@dataclass(frozen=True, slots=True)
class TrialMechanics:
    """What changes from one trial to the next in the CDM itself (drawn at each placement).

    ``distal_gain``: the curvature distribution (tip notch bends 1 + this times the base
    notch); ``play_scale``: the friction play (1 = nominal); ``stiffness_scale``: the notches'
    stiffness against external loads; ``tip_load_n``: a force at the tip, tool frame, N;
    ``obstacle_mm``: a rigid block ``(x0, x1, y_wall)`` beside the straight body that its
    surface (OD 18 mm) may not cross (S-shapes when the tendon bends the body into it).
    """

    distal_gain: float
    play_scale: float = 1.0
    stiffness_scale: float = 1.0
    tip_load_n: tuple[float, float] = (0.0, 0.0)
    obstacle_mm: tuple[float, ...] = ()


class CdmKinematics:
    """The hysteretic state of the 26 notches and the geometry that follows from it."""

    def __init__(self, params: TwinParams) -> None:
        self._p = params
        self._weights = np.asarray(params.notch_weights, dtype=np.float64)
        self._base_play = np.asarray(params.notch_play, dtype=np.float64)
        self._play = self._base_play.copy()
        self._v = np.zeros(params.n_notches, dtype=np.float64)
        self._range_rad = math.radians(params.tip_range_deg)
        self._notch_rad = np.zeros(params.n_notches, dtype=np.float64)
        self._trial = TrialMechanics(params.distal_gain)
        self.contact_force_n = 0.0
        self._index_cumulatives()
        # Where the load solve looks on the chain: fixed arc lengths, so placed once.
        n, length = params.n_notches, params.notch_length_mm
        self._hinge_arcs = np.append((np.arange(n, dtype=np.float64) + 0.5) * length,
                                     params.cdm_length_mm)
        self._contact_arcs = np.linspace(0.0, params.cdm_length_mm, 4 * n + 1)
        self._hinge_table = _arc_table(self._hinge_arcs, length, params.cdm_length_mm, n)
        self._hinge_contact_table = _arc_table(
            np.concatenate((self._hinge_arcs, self._contact_arcs)), length,
            params.cdm_length_mm, n)
        self._contact_notch = np.minimum((self._contact_arcs / length).astype(np.int64),
                                         n - 1).tolist()

    # --- state ------------------------------------------------------------------------------

    def update(self, steps_a: float, steps_b: float) -> None:
        """Move the notches to the actuator positions (call along a monotonic path)."""
        u = drive(steps_a, steps_b, self._p.max_steps)
        self._v = play_update(self._v, u, self._play)
        self._refresh()

    def _refresh(self) -> None:
        x = np.clip(self._v / (1.0 - self._play), -1.0, 1.0)
        tendon = self._weights * self._range_rad * shape_function(x, self._p.stiffening)
        t = self._trial
        if t.obstacle_mm or t.tip_load_n[0] or t.tip_load_n[1]:
            tendon = self._solve_loads(tendon)
        self._notch_rad = tendon
        self._index_cumulatives()

    def set_play_scale(self, scale: float) -> None:
        """Scale every notch's friction play (trial-to-trial friction scatter; 1 = nominal).

        Kept below 0.5 of the drive. Meant for the straight pose between trials, where every
        notch's effective drive is 0 whatever its play.
        """
        self._play = np.minimum(self._base_play * max(0.0, scale), 0.49)

    def set_trial(self, trial: TrialMechanics) -> None:
        """A new trial's mechanics (meant for the straight pose between trials, as above)."""
        self._trial = trial
        n = self._p.n_notches
        raw = 1.0 + max(trial.distal_gain, -0.9) * (
            np.arange(n, dtype=np.float64) / (n - 1) if n > 1 else np.zeros(n))
        self._weights = raw / raw.sum()
        self.set_play_scale(trial.play_scale)
        self._refresh()

    @property
    def trial(self) -> TrialMechanics:
        return self._trial

    # --- external loads -----------------------------------------------------------------------

    def _solve_loads(self, tendon: FloatArray) -> FloatArray:
        """Notch bends under the tendon plus a tip force and a post's reaction (fixed point).

        Each notch is a torsional spring whose compliance is its share of the tip range per
        tendon moment at full drive (``tendon_moment_nmm``), divided by the trial's stiffness
        scale: distal notches, which bend more under the tendon, give more under a load too.
        The block pushes across the straight axis with whatever force keeps the body (radius
        9 mm) from passing into it (solved by a few Newton steps on the penetration).

        Each iteration places the chain once and reads the hinges, the tip and the contact
        candidates off it together (the arc lengths' places on the chain are fixed, so found
        once): the same arithmetic as placing each set on its own, in a third of the numpy
        calls, since this runs at every substep of a motion, on the daemon's event loop.
        """
        p, t = self._p, self._trial
        n = p.n_notches
        compliance = self._weights * self._range_rad / (p.tendon_moment_nmm * t.stiffness_scale)
        tip_force = np.asarray(t.tip_load_n, dtype=np.float64)
        table = self._hinge_contact_table if t.obstacle_mm else self._hinge_table
        theta = tendon.copy()
        # Warm start from the last solution: the drive moves a little between updates.
        contact = self.contact_force_n if t.obstacle_mm else 0.0
        for _ in range(40):
            heading0, starts = _chain_starts(theta, p.notch_length_mm)
            pts = _points_on(theta, heading0, starts, table)
            hinges, tip = pts[:n], pts[n]
            moment = _moments(hinges, tip, tip_force)
            if t.obstacle_mm:
                at, normal, penetration, arc = self._contact(pts[n + 1:], t.obstacle_mm)
                if penetration > 0 or contact > 0:
                    # Newton on the penetration: the body's compliance at the contact point.
                    rel = at[None, :] - hinges[: arc + 1]
                    lever = rel[:, 0] * normal[1] - rel[:, 1] * normal[0]
                    g = float(np.sum(compliance[: arc + 1] * lever * lever))
                    # Half a Newton step: the contact point moves along the body as it bends.
                    contact = max(0.0, contact + 0.5 * penetration / max(g, 1e-9))
                    moment = moment + _moments(hinges, at, contact * normal, upto=arc)
            new = tendon + compliance * moment
            if float(np.max(np.abs(new - theta))) < 1e-6:
                theta = new
                break
            theta = new
        self.contact_force_n = contact
        return theta

    def _contact(self, pts: FloatArray, block: tuple[float, ...]
                 ) -> tuple[FloatArray, FloatArray, float, int]:
        """The body point deepest into the block, the push direction, the penetration
        (negative when clear of it), its notch; ``pts`` are the body's points at
        ``_contact_arcs`` (every quarter notch, base to tip).

        The block ``(x0, x1, y_wall)`` fills ``y >= y_wall`` (``y <= y_wall`` when negative)
        for ``x0 <= x <= x1``: a rigid obstacle beside the straight CDM; the body's surface
        (radius 9 mm) may not cross ``y_wall`` there.
        """
        x0, x1, wall = (float(v) for v in block)
        side = 1.0 if wall > 0 else -1.0
        reach = side * pts[:, 1] + self._p.outer_diameter_mm / 2.0 - side * wall
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1)
        if not inside.any():
            return pts[-1], np.array([0.0, -side]), -1.0, self._p.n_notches - 1
        k = int(np.flatnonzero(inside)[np.argmax(reach[inside])])
        return pts[k], np.array([0.0, -side]), float(reach[k]), self._contact_notch[k]

    def _index_cumulatives(self) -> None:
        # Cumulative bends (signed, positive part, negative part, and the squares of the parts
        # for the RFS strain model) at the notch boundaries, as plain floats: the sensors and
        # encoders ask for them at every sample.
        theta = self._notch_rad
        pos, neg = np.clip(theta, 0.0, None), np.clip(-theta, 0.0, None)
        self._theta: list[float] = theta.tolist()
        self._theta_pos: list[float] = pos.tolist()
        self._theta_neg: list[float] = neg.tolist()
        self._theta_pos2: list[float] = (pos * pos).tolist()
        self._theta_neg2: list[float] = (neg * neg).tolist()
        self._cum: list[float] = np.concatenate(([0.0], np.cumsum(theta))).tolist()
        self._cum_pos: list[float] = np.concatenate(([0.0], np.cumsum(pos))).tolist()
        self._cum_neg: list[float] = np.concatenate(([0.0], np.cumsum(neg))).tolist()
        self._cum_pos2: list[float] = np.concatenate(([0.0], np.cumsum(pos * pos))).tolist()
        self._cum_neg2: list[float] = np.concatenate(([0.0], np.cumsum(neg * neg))).tolist()

    @property
    def notch_angles_rad(self) -> FloatArray:
        """Bend of each notch, base first (a copy)."""
        return self._notch_rad.copy()

    @property
    def tip_angle_deg(self) -> float:
        """Tangent angle of the tip relative to the base axis."""
        return math.degrees(float(self._notch_rad.sum()))

    # --- geometry ---------------------------------------------------------------------------

    def angle_at_rad(self, arc_mm: float) -> float:
        """Accumulated bend from the base to arc length ``arc_mm`` (clipped to the CDM)."""
        i, frac = self._locate(arc_mm)
        return self._cum[i] + frac * self._theta[i]

    def bend_parts_between_rad(self, start_mm: float, end_mm: float) -> tuple[float, float]:
        """``(toward +y, toward -y)`` total bend inside the arc ``[start_mm, end_mm]``, both >= 0.

        Partial notches count by their overlap, as in :meth:`bend_between_rad`.
        """
        if end_mm <= start_mm:
            return (0.0, 0.0)
        i0, f0 = self._locate(start_mm)
        i1, f1 = self._locate(end_mm)
        pos = (self._cum_pos[i1] + f1 * self._theta_pos[i1]) - (
            self._cum_pos[i0] + f0 * self._theta_pos[i0])
        neg = (self._cum_neg[i1] + f1 * self._theta_neg[i1]) - (
            self._cum_neg[i0] + f0 * self._theta_neg[i0])
        return (max(0.0, pos), max(0.0, neg))

    def bend_squares_between_rad2(self, start_mm: float, end_mm: float) -> tuple[float, float]:
        """``(Σ θ+², Σ θ-²)`` of the notches inside ``[start_mm, end_mm]`` (by overlap)."""
        if end_mm <= start_mm:
            return (0.0, 0.0)
        i0, f0 = self._locate(start_mm)
        i1, f1 = self._locate(end_mm)
        pos = (self._cum_pos2[i1] + f1 * self._theta_pos2[i1]) - (
            self._cum_pos2[i0] + f0 * self._theta_pos2[i0])
        neg = (self._cum_neg2[i1] + f1 * self._theta_neg2[i1]) - (
            self._cum_neg2[i0] + f0 * self._theta_neg2[i0])
        return (max(0.0, pos), max(0.0, neg))

    def _locate(self, arc_mm: float) -> tuple[int, float]:
        """Notch index and fraction into it of an arc length (clipped to the CDM)."""
        n = self._p.n_notches
        x = min(max(arc_mm, 0.0), self._p.cdm_length_mm) / self._p.notch_length_mm
        i = min(int(x), n - 1)
        return i, x - i

    def bend_between_rad(self, start_mm: float, end_mm: float) -> FloatArray:
        """Per-notch bend inside the arc ``[start_mm, end_mm]`` (partial notches scaled)."""
        return self._overlap(start_mm, end_mm) * self._notch_rad

    def _overlap(self, start_mm: float, end_mm: float) -> FloatArray:
        length = self._p.notch_length_mm
        lo = np.arange(self._p.n_notches, dtype=np.float64) * length
        inside = np.minimum(end_mm, lo + length) - np.maximum(start_mm, lo)
        return np.clip(inside / length, 0.0, 1.0)

    def points_at(self, arc_mm: FloatArray) -> FloatArray:
        """Centreline points ``(N, 2)`` at the given arc lengths (each notch a circular arc)."""
        return _points_for(self._notch_rad, self._p.notch_length_mm, arc_mm,
                           self._p.cdm_length_mm)

    def centerline_mm(self) -> FloatArray:
        """The neutral axis, base to tip, ``POINTS_PER_NOTCH`` points per notch, ``(N, 2)``."""
        count = self._p.n_notches * POINTS_PER_NOTCH + 1
        return self.points_at(np.linspace(0.0, self._p.cdm_length_mm, count))

    def joint_positions_mm(self) -> FloatArray:
        """Positions ``(5, 2)`` of the marker joints 1..5 (mid-notch of each marker notch)."""
        arcs = np.array([self._p.marker_arc_mm(k) for k in range(1, 6)], dtype=np.float64)
        return self.points_at(arcs)

    def joint_angles_deg(self) -> FloatArray:
        """Tangent angle ``(5,)`` of the centreline at each marker joint."""
        rad = [self.angle_at_rad(self._p.marker_arc_mm(k)) for k in range(1, 6)]
        return np.degrees(np.array(rad, dtype=np.float64))


@dataclass(frozen=True, slots=True)
class _ArcTable:
    """Where fixed arc lengths fall on the chain: notch index, fraction into it, and that
    fraction's arc length (mm)."""

    idx: npt.NDArray[np.int64]
    frac: FloatArray
    frac_mm: FloatArray


def _arc_table(arc_mm: FloatArray, length: float, total_mm: float, n: int) -> _ArcTable:
    s = np.clip(np.asarray(arc_mm, dtype=np.float64), 0.0, total_mm)
    idx = np.minimum((s / length).astype(np.int64), n - 1)
    frac = (s - idx * length) / length
    return _ArcTable(idx, frac, frac * length)


def _chain_starts(theta: FloatArray, length: float) -> tuple[FloatArray, FloatArray]:
    """Heading and position ``(n + 1, 2)`` at the start of each notch of a chain of
    circular-arc notches bent by ``theta`` (the last row: the tip)."""
    heading0 = np.concatenate(([0.0], np.cumsum(theta)[:-1]))
    chord = _arc_chord(theta, length)
    mid_heading = heading0 + theta / 2.0
    starts = np.zeros((len(theta) + 1, 2), dtype=np.float64)
    starts[1:, 0] = np.cumsum(chord * np.cos(mid_heading))
    starts[1:, 1] = np.cumsum(chord * np.sin(mid_heading))
    return heading0, starts


def _points_on(theta: FloatArray, heading0: FloatArray, starts: FloatArray,
               table: _ArcTable) -> FloatArray:
    """Centreline points at the table's arc lengths, from :func:`_chain_starts`."""
    part = theta[table.idx] * table.frac
    c = _arc_chord(part, table.frac_mm)
    h = heading0[table.idx] + part / 2.0
    out = starts[table.idx]  # fancy indexing: a copy
    out[:, 0] += c * np.cos(h)
    out[:, 1] += c * np.sin(h)
    return out


def _points_for(theta: FloatArray, length: float, arc_mm: FloatArray,
                total_mm: float) -> FloatArray:
    """Centreline points at ``arc_mm`` of a chain of circular-arc notches bent by ``theta``."""
    heading0, starts = _chain_starts(theta, length)
    return _points_on(theta, heading0, starts,
                      _arc_table(arc_mm, length, total_mm, len(theta)))


def _moments(hinges: FloatArray, at: FloatArray, force: FloatArray,
             upto: int | None = None) -> FloatArray:
    """z-moment (N·mm) of ``force`` applied at ``at`` about each hinge proximal to it."""
    lever = at[None, :] - hinges
    m = lever[:, 0] * force[1] - lever[:, 1] * force[0]
    if upto is not None:
        m[upto + 1:] = 0.0
    return np.asarray(m, dtype=np.float64)


def _arc_chord(theta: FloatArray, length: FloatArray | float) -> FloatArray:
    """Chord of a circular arc of bend ``theta`` and arc length ``length`` (exact at 0)."""
    half = np.asarray(theta, dtype=np.float64) / 2.0
    # sinc form: 2 L sin(θ/2)/θ, with np.sinc(x) = sin(πx)/(πx).
    return np.asarray(length, dtype=np.float64) * np.sinc(half / np.pi)
