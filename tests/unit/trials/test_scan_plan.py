"""The ``scan`` trial pattern (issue 15): bend levels held while both racks sweep the depth."""

from __future__ import annotations

import itertools

import pytest
from pydantic import ValidationError

from cdmsense.trials.scan_plan import SCAN_DEPTHS, SCAN_MAX_MM, SCAN_MIN_MM, scan_levels
from cdmsense.trials.spec import PATTERNS, CampaignSpec, TrialSpec, step_plan


def test_a_scan_trial_holds_each_level_while_the_racks_sweep_down_and_back() -> None:
    spec = TrialSpec(section=3, pattern="scan", direction="both", max_steps=1440, increment=10)
    plan = step_plan(spec)
    per_level = 2 * SCAN_DEPTHS - 1
    levels = scan_levels(spec)
    assert levels == [360, 720, 1080, 1440]
    assert len(plan) == spec.total_rows == 2 * (len(levels) * per_level + 1)
    assert spec.rows_per_direction == len(levels) * per_level + 1
    first = plan[:per_level]
    assert {s.target_steps for s in first} == {360} and {s.actuator for s in first} == {"A"}
    depths = [s.scan_depth_mm for s in first]
    assert depths[0] == SCAN_MIN_MM and depths[SCAN_DEPTHS - 1] == SCAN_MAX_MM
    assert depths == depths[::-1]  # down and back
    down = depths[:SCAN_DEPTHS]
    assert all(a < b for a, b in itertools.pairwise(down))
    # Each direction ends straight, at the shallowest depth; then B's levels.
    back = plan[len(levels) * per_level]
    assert (back.target_steps, back.phase, back.scan_depth_mm) == (0, "straighten", SCAN_MIN_MM)
    assert plan[-1].actuator == "B" and plan[-1].target_steps == 0
    assert [s.index for s in plan] == list(range(len(plan)))


def test_small_ranges_keep_distinct_rising_levels_in_increments() -> None:
    spec = TrialSpec(section=1, pattern="scan", direction="positive", max_steps=20,
                     increment=10)
    assert scan_levels(spec) == [10, 20]
    assert all(s.target_steps % 10 == 0 for s in step_plan(spec))


def test_campaigns_take_scan_but_mixed_never_picks_it() -> None:
    campaign = CampaignSpec(sections=[3], repeats=2, pattern="scan")
    assert [t.pattern for t in campaign.trial_specs()] == ["scan", "scan"]
    mixed = CampaignSpec(sections=[3], repeats=5, pattern="mixed")
    assert "scan" not in {t.pattern for t in mixed.trial_specs()}
    assert "scan" not in PATTERNS
    with pytest.raises(ValidationError):
        TrialSpec(section=3, pattern="mixed")
    # Other patterns' rows have no scan depth: the runner never slides during them.
    assert all(s.scan_depth_mm is None for s in step_plan(TrialSpec(section=3)))


def test_the_scan_levels_and_sweep_depths_are_fields_of_the_spec() -> None:
    spec = TrialSpec(section=3, pattern="scan", direction="positive", max_steps=1200,
                     increment=10, scan_levels=3, scan_depths=5, scan_min_mm=2.0,
                     scan_max_mm=60.0)
    plan = step_plan(spec)
    assert scan_levels(spec) == [400, 800, 1200]
    per_level = 2 * 5 - 1
    assert len(plan) == spec.total_rows == 3 * per_level + 1
    depths = [s.scan_depth_mm for s in plan[:per_level]]
    assert depths == [2.0, 16.5, 31.0, 45.5, 60.0, 45.5, 31.0, 16.5, 2.0]
    assert plan[-1].scan_depth_mm == 2.0 and plan[-1].target_steps == 0
    # A campaign hands them to each of its trials; the defaults are the shipped plan's.
    campaign = CampaignSpec(sections=[2, 4], pattern="scan", scan_levels=2, scan_depths=3)
    assert {(t.scan_levels, t.scan_depths) for t in campaign.trial_specs()} == {(2, 3)}
    default = TrialSpec(section=3, pattern="scan")
    assert (default.scan_levels, default.scan_depths, default.scan_min_mm,
            default.scan_max_mm) == (4, SCAN_DEPTHS, SCAN_MIN_MM, SCAN_MAX_MM)


@pytest.mark.parametrize("bad", [
    {"scan_levels": 0}, {"scan_levels": 13}, {"scan_depths": 1}, {"scan_depths": 41},
    {"scan_min_mm": -1.0}, {"scan_max_mm": 95.0}, {"scan_min_mm": 40.0, "scan_max_mm": 40.0},
    {"scan_min_mm": 50.0, "scan_max_mm": 20.0}, {"scan_max_mm": float("nan")},
    {"scan_levels": "4"}, {"scan_levels": 2.5}, {"scan_depths": True},
])
def test_bad_scan_fields_are_refused_with_their_name(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError, match="scan_"):
        TrialSpec(section=3, pattern="scan", **bad)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="scan_"):
        CampaignSpec(sections=[3], pattern="scan", **bad)  # type: ignore[arg-type]
