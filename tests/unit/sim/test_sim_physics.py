"""Physics sanity of the twin: kinematics, hysteresis, RFS, encoders, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmsense.clock import ManualClock
from cdmsense.sim.cdm import CdmKinematics
from cdmsense.sim.params import TwinParams
from cdmsense.sim.rfs import active_region_mm, divider_adc, static_resistance_ohm
from cdmsense.sim.world import ActuatorName, TwinWorld

P = TwinParams()
STEPS = list(range(0, P.max_steps + 1, 10))


def cycle(kin: CdmKinematics, actuator: ActuatorName = "A") -> tuple[np.ndarray, np.ndarray]:
    """Joint angles (deg) on the bend and the straighten branch, rows indexed by step count."""

    def at(s: int) -> np.ndarray:
        kin.update(s, 0) if actuator == "A" else kin.update(0, s)
        return kin.joint_angles_deg()

    bend = np.array([at(s) for s in STEPS])
    straighten = np.array([at(s) for s in reversed(STEPS)])[::-1]
    return bend, straighten


def hysteresis_width_deg(params: TwinParams) -> np.ndarray:
    bend, straighten = cycle(CdmKinematics(params))
    width: np.ndarray = np.max(np.abs(straighten - bend), axis=0)
    return width


def world_at(params: TwinParams = P) -> tuple[TwinWorld, ManualClock]:
    clock = ManualClock()
    return TwinWorld(params, clock), clock


def settle(world: TwinWorld, clock: ManualClock, seconds: float) -> None:
    clock.advance(seconds)
    world.advance()


def test_full_range_reached_at_max_steps_of_each_actuator() -> None:
    kin = CdmKinematics(P)
    kin.update(P.max_steps, 0)
    assert kin.tip_angle_deg == pytest.approx(90.0, abs=1e-6)
    kin.update(0, 0)
    assert kin.tip_angle_deg == pytest.approx(0.0, abs=1e-6)
    kin.update(0, P.max_steps)
    assert kin.tip_angle_deg == pytest.approx(-90.0, abs=1e-6)


def test_straight_pose_is_the_x_axis() -> None:
    kin = CdmKinematics(P)
    line = kin.centerline_mm()
    assert np.allclose(line[:, 1], 0.0)
    assert line[-1, 0] == pytest.approx(P.cdm_length_mm)
    joints = kin.joint_positions_mm()
    assert joints.shape == (5, 2)
    assert np.allclose(joints[:, 0], [P.marker_arc_mm(k) for k in range(1, 6)])


def test_bending_keeps_arc_length_and_curls_toward_the_tendon() -> None:
    kin = CdmKinematics(P)
    kin.update(P.max_steps, 0)
    line = kin.centerline_mm()
    length = np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1))
    assert length == pytest.approx(P.cdm_length_mm, rel=1e-3)  # chords of arcs: a hair shorter
    assert np.all(kin.joint_positions_mm()[:, 1] > 0)
    kin.update(0, P.max_steps)
    assert np.all(kin.joint_positions_mm()[:, 1] < 0)


def test_hysteresis_present_and_larger_at_the_tip() -> None:
    bend, straighten = cycle(CdmKinematics(P))
    width = np.max(np.abs(straighten - bend), axis=0)
    assert width[0] > 0.1
    assert width[4] > 3 * width[0]
    assert np.all(np.diff(width) > 0)
    # The friction play itself grows toward the tip, not only the accumulated angle.
    kin = CdmKinematics(P)
    kin.update(720, 0)
    loaded = kin.notch_angles_rad
    kin.update(P.max_steps, 0)
    kin.update(720, 0)
    relative = (kin.notch_angles_rad - loaded) / loaded
    assert relative[-1] > 2 * relative[0] > 0
    # Friction keeps the CDM more bent on the way back, and the loop closes at both ends.
    assert np.all(straighten[1:-1, 4] > bend[1:-1, 4])
    assert np.allclose(straighten[[0, -1]], bend[[0, -1]])


def test_hysteresis_mirrors_for_actuator_b() -> None:
    bend_a, back_a = cycle(CdmKinematics(P), "A")
    bend_b, back_b = cycle(CdmKinematics(P), "B")
    assert np.allclose(bend_b, -bend_a)
    assert np.allclose(back_b, -back_a)


def test_pretension_reduces_hysteresis() -> None:
    slack = hysteresis_width_deg(dataclasses.replace(P, pretension=0.3))
    nominal = hysteresis_width_deg(P)
    tight = hysteresis_width_deg(dataclasses.replace(P, pretension=3.0))
    assert np.all(slack > nominal)
    assert np.all(nominal > tight)


def test_curvature_is_not_constant() -> None:
    kin = CdmKinematics(P)
    kin.update(720, 0)
    notch = np.degrees(kin.notch_angles_rad)
    assert notch[-1] > 2 * notch[0]  # distal notches bend more: a C-shape, not an arc
    assert np.all(np.diff(notch) > 0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, P.max_steps), min_size=1, max_size=12))
def test_angles_stay_in_range_for_any_command_sequence(targets: list[int]) -> None:
    kin = CdmKinematics(P)
    for t in targets:
        kin.update(t, 0)
        assert -1e-9 <= kin.tip_angle_deg <= 90.0 + 1e-9


def test_rfs_responds_mainly_to_its_own_side() -> None:
    world, clock = world_at()
    world.move_rack_by_hand("B", P.section_depth_counts(5))
    settle(world, clock, 30)
    flat_l, flat_r = world.rfs_resistance_ohm()
    assert flat_l == pytest.approx(P.rfs_flat_ohm, rel=0.01)

    world.move_actuator("A", P.max_steps)
    settle(world, clock, 30)
    plus_l, plus_r = world.rfs_resistance_ohm()
    world.move_actuator("A", 0)
    settle(world, clock, 30)
    world.move_actuator("B", P.max_steps)
    settle(world, clock, 30)
    minus_l, minus_r = world.rfs_resistance_ohm()

    assert plus_l - flat_l > 10 * (minus_l - flat_l)
    assert minus_r - flat_r > 10 * (plus_r - flat_r)
    assert plus_l > 3 * flat_l  # "bent much higher"
    assert abs(minus_l - flat_l) < 0.15 * flat_l  # "barely changing"


def test_rfs_only_feels_the_bend_inside_its_active_length() -> None:
    shallow, clock_s = world_at()
    deep, clock_d = world_at()
    shallow.move_rack_by_hand("L", P.section_depth_counts(1))
    deep.move_rack_by_hand("L", P.section_depth_counts(5))
    for w, c in ((shallow, clock_s), (deep, clock_d)):
        w.move_actuator("A", 1000)
        settle(w, c, 30)
    assert deep.rfs_resistance_ohm()[0] > 2 * shallow.rfs_resistance_ohm()[0]
    assert shallow.rfs_resistance_ohm()[0] > P.rfs_flat_ohm * 1.05  # but joint 1 is felt too


def test_divider_maps_flat_to_mid_scale_and_rises_with_resistance() -> None:
    assert divider_adc(P.divider_ohm, P) == pytest.approx(P.adc_max / 2)
    r = [static_resistance_ohm(x, 0.0, P) for x in (0.0, 0.5, 1.0, 1.5)]
    adc = [divider_adc(x, P) for x in r]
    assert np.all(np.diff(adc) > 0)
    assert 0 < adc[0] < adc[-1] < P.adc_max


def test_drift_after_a_step_relaxes_with_the_creep_time_constant() -> None:
    world, clock = world_at()
    world.move_rack_by_hand("L", P.section_depth_counts(5))
    world.move_actuator("A", P.max_steps)
    settle(world, clock, P.max_steps / P.actuator_speed_steps_s)
    just_after = world.rfs_resistance_ohm()[0]
    settle(world, clock, P.rfs_creep_tau_s)
    one_tau = world.rfs_resistance_ohm()[0]
    settle(world, clock, 20 * P.rfs_creep_tau_s)
    settled = world.rfs_resistance_ohm()[0]
    assert settled > one_tau > just_after
    # After one time constant about 1/e of the remaining creep is left (first-order relaxation).
    assert (settled - one_tau) / (settled - just_after) == pytest.approx(np.exp(-1), abs=0.08)
    drift_adc = divider_adc(settled, P) - divider_adc(just_after, P)
    assert drift_adc > 3 * P.adc_noise_lsb / np.sqrt(P.oversample)  # well above sample noise


def test_adc_noise_is_a_few_lsb_and_oversampled_values_carry_fractions() -> None:
    world, _ = world_at()
    samples = np.array([world.rfs_adc() for _ in range(400)])
    std = samples.std(axis=0)
    expected = P.adc_noise_lsb / np.sqrt(P.oversample)
    assert np.all((0.6 * expected < std) & (std < 1.6 * expected))
    assert np.any(samples % 1 != 0)
    assert np.all(samples * P.oversample % 1 == 0)  # means of integer reads


def test_delta_e_opposite_signs_growing_with_bend_and_quantised() -> None:
    world, clock = world_at()
    world.move_rack_by_hand("B", P.section_depth_counts(5))
    e0 = np.array(world.encoder_mm())
    deltas = []
    for target in (360, 720, 1080, 1440):
        world.move_actuator("A", target)
        settle(world, clock, 5)
        deltas.append(np.array(world.encoder_mm()) - e0)
    d = np.array(deltas)
    assert np.all(d[:, 0] < 0) and np.all(d[:, 1] > 0)  # left channel is on the concave side
    assert np.all(np.diff(np.abs(d), axis=0) > 0)
    # Up to the tip section the channel shortens by offset x angle there (~10 mm at 90°).
    theta5 = np.radians(world.joint_angles_deg()[4])
    assert d[-1, 1] == pytest.approx(P.channel_offset_mm * theta5, abs=P.mm_per_count)
    el, er = world.encoder_counts()
    assert isinstance(el, int) and isinstance(er, int)
    assert np.allclose(np.array(world.encoder_mm()) / P.mm_per_count,
                       np.round(np.array(world.encoder_mm()) / P.mm_per_count))
    # Quantisation: the true change is within half a count of what the encoder reports.
    true_l, _ = world.delta_e_mm()
    assert abs(true_l - d[-1, 0]) <= P.mm_per_count / 2 + 1e-9


def test_rack_slides_at_its_speed_and_lands_on_the_count() -> None:
    world, clock = world_at()
    target = P.section_depth_counts(3)
    world.slide_rack("L", target)
    expected_s = target * P.mm_per_count / P.rack_speed_mm_s
    assert world.motion_end_s() == pytest.approx(expected_s, rel=1e-6)
    settle(world, clock, expected_s / 2)
    assert world.rack_moving("L") and 0 < world.encoder_counts()[0] < target
    settle(world, clock, expected_s)
    assert not world.rack_moving("L")
    assert world.encoder_counts() == (target, 0)


def test_encoders_zero_and_hand_moves_without_slide() -> None:
    world, _ = world_at(dataclasses.replace(P, slide=False))
    with pytest.raises(RuntimeError):
        world.slide_rack("L", 100)
    world.move_rack_by_hand("R", 1234)
    assert world.encoder_counts() == (0, 1234)
    world.zero_encoders()
    assert world.encoder_counts() == (0, 0)
    assert world.rfs_tip_depth_mm()[1] == pytest.approx(1234 * P.mm_per_count, abs=0.01)


def test_actuator_moves_at_finite_speed() -> None:
    world, clock = world_at()
    world.move_actuator("A", 400)
    settle(world, clock, 0.5)
    assert world.actuator_steps() == (200, 0) and world.moving
    settle(world, clock, 0.5)
    assert world.actuator_steps() == (400, 0) and not world.moving
    with pytest.raises(ValueError):
        world.move_actuator("B", P.max_steps + 1)


def run_script(seed: int) -> list[tuple[float, ...]]:
    world, clock = world_at(dataclasses.replace(P, seed=seed))
    world.move_rack_by_hand("B", P.section_depth_counts(4))
    rows: list[tuple[float, ...]] = []
    for target in (300, 900, 1440, 700, 0):
        world.move_actuator("A", target)
        for _ in range(10):
            settle(world, clock, 0.1)
            rows.append((*world.rfs_adc(), *world.encoder_counts(), world.tip_angle_deg))
    return rows


def test_same_seed_same_data_other_seed_other_noise() -> None:
    assert run_script(7) == run_script(7)
    assert run_script(7) != run_script(8)


def test_section_depths_increase_toward_the_tip() -> None:
    depths = [P.section_depth_counts(k) for k in range(1, 6)]
    assert depths == sorted(depths)
    assert depths[-1] < P.max_depth_counts
    assert depths[0] * P.mm_per_count == pytest.approx(4.5 * P.notch_length_mm, abs=P.mm_per_count)
    with pytest.raises(ValueError):
        P.section_depth_counts(6)


def test_params_are_validated_and_frozen() -> None:
    with pytest.raises(ValueError):
        TwinParams(actuator_speed_steps_s=float("inf"))
    with pytest.raises(ValueError):
        TwinParams(marker_notches=(5, 10, 15, 20))
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.seed = 3  # type: ignore[misc]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, P.max_steps), st.integers(0, P.max_steps),
       st.floats(-10, 120), st.floats(-10, 120))
def test_fast_cumulative_bends_match_the_per_notch_overlap(
    a: int, b: int, start: float, end: float
) -> None:
    kin = CdmKinematics(P)
    kin.update(a, b)
    per_notch = kin.bend_between_rad(start, end)
    pos, neg = kin.bend_parts_between_rad(start, end)
    assert pos == pytest.approx(float(np.clip(per_notch, 0, None).sum()), abs=1e-9)
    assert neg == pytest.approx(float(np.clip(-per_notch, 0, None).sum()), abs=1e-9)
    assert kin.angle_at_rad(end) == pytest.approx(float(kin.bend_between_rad(0, end).sum()),
                                                  abs=1e-9)


def test_active_region_is_the_last_95_mm_before_the_tip_inside_the_cdm() -> None:
    assert active_region_mm(50.0, P) == (0.0, 50.0)
    start, end = active_region_mm(P.cdm_length_mm, P)
    assert end == P.cdm_length_mm
    assert start == pytest.approx(P.cdm_length_mm - P.rfs_active_length_mm)  # 6.89 mm uncovered
    assert active_region_mm(-5.0, P) == (0.0, 0.0)  # withdrawn: nothing inside
    kin = CdmKinematics(P)
    kin.update(P.max_steps, 0)
    covered = kin.bend_parts_between_rad(*active_region_mm(P.cdm_length_mm, P))[0]
    assert covered < np.radians(90.0) - kin.angle_at_rad(start) + 1e-9
    assert covered == pytest.approx(np.radians(90.0) - kin.angle_at_rad(start))
