"""The load solve (sim/cdm.py) gives bit for bit what it gave before it was made cheaper.

The reference below is the solve as it was (commit 93dafd5: each iteration placed the chain
twice, once for the hinges and the tip and once for the contact candidates, finding the arc
lengths' places anew each time). Every call the twin makes along whole motions, with an
obstacle, a tip load, both, and the realistic profile's per-trial scatter, is checked against it
with the same inputs: the notch angles and the contact force must be equal, not close.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cdmsense.clock import ManualClock
from cdmsense.sim.cdm import CdmKinematics, FloatArray, TrialMechanics, _moments
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld

# --- the solve as it was ----------------------------------------------------------------------


def _old_arc_chord(theta: FloatArray, length: FloatArray | float) -> FloatArray:
    half = np.asarray(theta, dtype=np.float64) / 2.0
    return np.asarray(length, dtype=np.float64) * np.sinc(half / np.pi)


def _old_points_for(theta: FloatArray, length: float, arc_mm: FloatArray,
                    total_mm: float) -> FloatArray:
    n = len(theta)
    heading0 = np.concatenate(([0.0], np.cumsum(theta)[:-1]))
    chord = _old_arc_chord(theta, length)
    mid_heading = heading0 + theta / 2.0
    starts = np.zeros((n + 1, 2), dtype=np.float64)
    starts[1:, 0] = np.cumsum(chord * np.cos(mid_heading))
    starts[1:, 1] = np.cumsum(chord * np.sin(mid_heading))
    s = np.clip(np.asarray(arc_mm, dtype=np.float64), 0.0, total_mm)
    idx = np.minimum((s / length).astype(np.int64), n - 1)
    frac = (s - idx * length) / length
    part = theta[idx] * frac
    c = _old_arc_chord(part, frac * length)
    h = heading0[idx] + part / 2.0
    out = starts[idx].copy()
    out[:, 0] += c * np.cos(h)
    out[:, 1] += c * np.sin(h)
    return out


def _old_solve(p: TwinParams, t: TrialMechanics, weights: FloatArray, range_rad: float,
               contact_start: float, tendon: FloatArray) -> tuple[FloatArray, float]:
    length = p.notch_length_mm

    def hinges_and_tip(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        mids = (np.arange(p.n_notches, dtype=np.float64) + 0.5) * length
        pts = _old_points_for(theta, length, np.append(mids, p.cdm_length_mm), p.cdm_length_mm)
        return pts[:-1], pts[-1]

    def contact_of(theta: FloatArray, block: tuple[float, ...]
                   ) -> tuple[FloatArray, FloatArray, float, int]:
        arcs = np.linspace(0.0, p.cdm_length_mm, 4 * p.n_notches + 1)
        pts = _old_points_for(theta, length, arcs, p.cdm_length_mm)
        x0, x1, wall = (float(v) for v in block)
        side = 1.0 if wall > 0 else -1.0
        reach = side * pts[:, 1] + p.outer_diameter_mm / 2.0 - side * wall
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1)
        if not inside.any():
            return pts[-1], np.array([0.0, -side]), -1.0, p.n_notches - 1
        k = int(np.flatnonzero(inside)[np.argmax(reach[inside])])
        arc = min(int(arcs[k] / length), p.n_notches - 1)
        return pts[k], np.array([0.0, -side]), float(reach[k]), arc

    compliance = weights * range_rad / (p.tendon_moment_nmm * t.stiffness_scale)
    tip_force = np.asarray(t.tip_load_n, dtype=np.float64)
    theta = tendon.copy()
    contact = contact_start if t.obstacle_mm else 0.0
    for _ in range(40):
        hinges, tip = hinges_and_tip(theta)
        moment = _moments(hinges, tip, tip_force)
        if t.obstacle_mm:
            at, normal, penetration, arc = contact_of(theta, t.obstacle_mm)
            if penetration > 0 or contact > 0:
                rel = at[None, :] - hinges[: arc + 1]
                lever = rel[:, 0] * normal[1] - rel[:, 1] * normal[0]
                g = float(np.sum(compliance[: arc + 1] * lever * lever))
                contact = max(0.0, contact + 0.5 * penetration / max(g, 1e-9))
                moment = moment + _moments(hinges, at, contact * normal, upto=arc)
        new = tendon + compliance * moment
        if float(np.max(np.abs(new - theta))) < 1e-6:
            theta = new
            break
        theta = new
    return theta, contact


# --- the check --------------------------------------------------------------------------------


def _checked(kin: CdmKinematics, calls: list[tuple[float, float]]) -> None:
    """Make every solve of ``kin`` also run the reference on the same inputs and compare."""
    solve = kin._solve_loads

    def both(tendon: FloatArray) -> FloatArray:
        expected, expected_contact = _old_solve(
            kin._p, kin._trial, kin._weights.copy(), kin._range_rad, kin.contact_force_n,
            tendon)
        got = solve(tendon)
        assert np.array_equal(got, expected), np.max(np.abs(got - expected))
        assert kin.contact_force_n == expected_contact
        calls.append((float(np.max(np.abs(got))), kin.contact_force_n))
        return got

    kin._solve_loads = both  # type: ignore[method-assign]


CASES: dict[str, dict[str, Any]] = {
    "obstacle +y": {"obstacle_mm": (40.0, 80.0, 12.0)},
    "obstacle -y, near the tip": {"obstacle_mm": (90.0, 130.0, -10.0)},
    "tip load": {"tip_load_n": (0.2, -0.5)},
    "tip load scatter and obstacle": {"tip_load_sigma_n": 0.3,
                                      "obstacle_mm": (30.0, 70.0, 11.0)},
}


@pytest.mark.parametrize("overrides", CASES.values(), ids=list(CASES))
def test_the_load_solve_is_unchanged_along_whole_motions(overrides: dict[str, Any]) -> None:
    # Fast actuators: fewer substeps (the reference is slow), the same solve at each.
    params = TwinParams.realistic(3, actuator_speed_steps_s=2000.0, **overrides)
    clock = ManualClock()
    world = TwinWorld(params, clock)
    calls: list[tuple[float, float]] = []
    _checked(world._cdm, calls)
    t = 0.0
    # Both directions, a reversal mid-way (the play operator's other branch), and a new
    # placement (a new trial's mechanics) between.
    for actuator, target in (("A", params.max_steps), ("A", 500), ("A", 0), ("B", 1200),
                             ("B", 0)):
        world.move_actuator(actuator, target)  # type: ignore[arg-type]
        while world.moving:
            t += 0.05
            world.advance_to(t)
        if world.actuator_steps() == (0, 0) and params.slide:
            world.slide_rack("B", 300)
            while world.moving:
                t += 0.05
                world.advance_to(t)
    assert len(calls) > 300  # the solve really ran, at every substep
    assert max(bend for bend, _ in calls) > 0.05  # rad a notch: well bent, not only near straight
    if params.obstacle_mm:
        assert max(force for _, force in calls) > 0.5  # N: the body pressed on the block
