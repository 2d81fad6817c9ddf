"""A trial's row count is counted from its pattern's draws, not built (issue 12, item 2).

``TrialSpec.total_rows`` is asked on the event loop for every trial of a request (a campaign
of 200 explicit trials, its plan): building each step plan to count it took 9 s for 200
``holds`` trials of 5800 rows, and ``/api/health`` stalled as long. The count must equal the
plan's length for every pattern, increment, range and seed.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from cdmsense.trials.spec import CampaignSpec, TrialSpec, _target_count, _targets, step_plan


@settings(max_examples=300, deadline=None)
@given(pattern=st.sampled_from(["paper", "partial", "reversals", "holds"]),
       increment=st.integers(1, 100), multiple=st.integers(1, 1440),
       seed=st.integers(0, 2**31 - 1), direction=st.sampled_from(["positive", "negative", "both"]))
def test_the_count_is_the_length_of_the_plan(pattern: str, increment: int, multiple: int,
                                             seed: int, direction: str) -> None:
    max_steps = min(multiple * increment, 1440 // increment * increment)
    if max_steps < 10:
        max_steps = (10 + increment - 1) // increment * increment
    spec = TrialSpec.model_validate({"section": 1, "pattern": pattern, "increment": increment,
                                     "max_steps": max_steps, "pattern_seed": seed,
                                     "direction": direction})
    for i in range(len(spec.directions)):
        assert _target_count(spec, i) == len(_targets(spec, i))
    assert spec.total_rows == len(step_plan(spec))


def test_a_large_campaign_is_counted_without_building_its_plans() -> None:
    trials = [{"section": 1 + i % 5, "max_steps": 1440, "increment": 1, "pattern": pattern,
               "pattern_seed": i} for i, pattern in
              enumerate(["holds", "partial", "reversals"] * 67)][:200]
    spec = CampaignSpec.model_validate({"trials": trials})
    counted = [t.total_rows for t in spec.trial_specs()]
    assert counted[:3] == [len(step_plan(t)) for t in spec.trial_specs()[:3]]
    assert sum(counted) > 1_000_000  # the size of the request that stalled the loop
