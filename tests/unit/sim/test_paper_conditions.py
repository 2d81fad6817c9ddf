"""TwinParams.paper_conditions: noisier than the default in the ways it claims, and seeded."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cdmsense.clock import ManualClock
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld


def _world(params: TwinParams) -> tuple[TwinWorld, ManualClock]:
    clock = ManualClock()
    return TwinWorld(params, clock), clock


def _trial(world: TwinWorld, clock: ManualClock, section: int) -> dict[str, object]:
    """Place the racks at a section, read the flat sensors, bend fully and back to half."""
    p = world.params
    world.slide_rack("B", p.section_depth_counts(section))
    clock.advance(30.0)
    world.advance()
    flat = np.mean([world.rfs_adc() for _ in range(200)], axis=0)
    world.move_actuator("A", p.max_steps)
    clock.advance(10.0)
    world.advance()
    world.move_actuator("A", p.max_steps // 2)
    clock.advance(10.0)
    world.advance()
    half_tip = world.tip_angle_deg
    world.move_actuator("A", 0)
    clock.advance(10.0)
    world.advance()
    return {"flat": flat, "half_tip": half_tip, "seat": world.seat_offset_mm(),
            "depth": world.rfs_tip_depth_mm(), "play": world.play_scale()}


def test_defaults_untouched() -> None:
    base = TwinParams()
    paper = TwinParams.paper_conditions()
    changed = {f.name for f in dataclasses.fields(TwinParams)
               if getattr(base, f.name) != getattr(paper, f.name)}
    assert changed == {"adc_noise_lsb", "rfs_offset_sigma", "rfs_drift_sigma_per_s",
                       "hysteresis_trial_sigma", "placement_sigma_mm", "camera_noise_mm"}
    assert not base.has_trial_variation and paper.has_trial_variation
    assert base.camera_noise_mm == pytest.approx(0.13 / 10.37)
    assert paper.adc_noise_lsb > base.adc_noise_lsb
    assert paper.camera_noise_mm > base.camera_noise_mm
    assert TwinParams.paper_conditions(7, watchdog_s=20.0).watchdog_s == 20.0
    assert TwinParams.paper_conditions(7).seed == 7
    with pytest.raises(ValueError):
        TwinParams(placement_sigma_mm=-1.0)


def test_default_world_is_repeatable_from_trial_to_trial() -> None:
    world, clock = _world(TwinParams(seed=3))
    trials = [_trial(world, clock, 5) for _ in range(3)]
    assert all(t["seat"] == (0.0, 0.0) and t["play"] == 1.0 for t in trials)
    assert len({t["half_tip"] for t in trials}) == 1
    # Only averaged ADC noise (the first trial's virgin sensors read lower, docs/training.md).
    flats = np.array([t["flat"] for t in trials[1:]])
    assert np.ptp(flats, axis=0).max() < 0.5


def test_paper_conditions_vary_from_trial_to_trial() -> None:
    params = TwinParams.paper_conditions(seed=3)
    world, clock = _world(params)
    trials = [_trial(world, clock, 5) for _ in range(7)][1:]  # past the virgin-sensor trial
    # Friction scatter: the unloading branch's tip angle differs from trial to trial.
    tips = [float(t["half_tip"]) for t in trials]  # type: ignore[arg-type]
    assert np.ptp(tips) > 0.3
    assert len({t["play"] for t in trials}) == 6
    # Baseline offset of the flat reading: several LSB between trials, far above ADC noise.
    flats = np.array([t["flat"] for t in trials])
    assert np.ptp(flats, axis=0).min() > 2.0
    # Placement: the tip sits off the section by a fraction of a mm, encoders still on target.
    target = params.marker_arc_mm(5)
    offs = np.array([np.subtract(t["depth"], target) for t in trials])  # type: ignore[arg-type]
    assert 0.02 < np.abs(offs).max() < 1.5
    assert np.allclose(offs, [t["seat"] for t in trials], atol=0.03)


def test_paper_conditions_are_deterministic_with_a_seed() -> None:
    def run(seed: int) -> list[dict[str, object]]:
        world, clock = _world(TwinParams.paper_conditions(seed=seed))
        return [_trial(world, clock, k) for k in (1, 3, 5)]

    a, b, c = run(11), run(11), run(12)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x["flat"], y["flat"])  # type: ignore[arg-type]
        assert x["half_tip"] == y["half_tip"] and x["seat"] == y["seat"]
    assert [x["seat"] for x in a] != [x["seat"] for x in c]


def test_drift_grows_with_time_within_a_placement() -> None:
    params = TwinParams.paper_conditions(seed=5, rfs_offset_sigma=0.0, adc_noise_lsb=0.0,
                                         rfs_drift_sigma_per_s=1e-4)
    world, clock = _world(params)
    world.slide_rack("B", params.section_depth_counts(3))
    clock.advance(30.0)
    world.advance()
    r0 = world.rfs_resistance_ohm()
    clock.advance(300.0)
    world.advance()
    r1 = world.rfs_resistance_ohm()
    assert abs(r1[0] - r0[0]) > 1.0 and abs(r1[1] - r0[1]) > 1.0
