"""The trial and campaign specs: validation and the step plan."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from cdmsense.trials.spec import CampaignSpec, TrialSpec, step_plan


def test_default_direction_gives_289_rows_and_both_578() -> None:
    one = TrialSpec(section=1, direction="positive")
    plan = step_plan(one)
    assert len(plan) == one.total_rows == 289
    assert [s.target_steps for s in plan[:3]] == [0, 10, 20]
    assert plan[144].target_steps == 1440 and plan[144].phase == "bend"
    assert plan[145].target_steps == 1430 and plan[145].phase == "straighten"
    assert plan[-1].target_steps == 0
    assert sum(s.phase == "bend" for s in plan) == 145
    assert sum(s.phase == "straighten" for s in plan) == 144
    assert {s.actuator for s in plan} == {"A"}

    both = TrialSpec(section=3)
    plan = step_plan(both)
    assert both.direction == "both" and len(plan) == both.total_rows == 578
    assert [s.index for s in plan] == list(range(578))
    assert {s.actuator for s in plan[:289]} == {"A"} and {s.actuator for s in plan[289:]} == {"B"}
    assert plan[289].direction == "negative" and plan[289].target_steps == 0


def test_negative_uses_actuator_b() -> None:
    plan = step_plan(TrialSpec(section=5, direction="negative", max_steps=100, increment=50))
    assert [(s.actuator, s.target_steps, s.phase) for s in plan] == [
        ("B", 0, "bend"), ("B", 50, "bend"), ("B", 100, "bend"),
        ("B", 50, "straighten"), ("B", 0, "straighten")]


@pytest.mark.parametrize(("field", "value"), [
    ("section", 0), ("section", 6), ("direction", "up"), ("max_steps", 5),
    ("max_steps", 1450), ("increment", 0), ("increment", 101), ("settle_s", -0.1),
    ("settle_s", 10.5), ("samples_per_step", 0), ("samples_per_step", 201),
    ("frames_per_step", -1), ("frames_per_step", 31), ("label", "x" * 201),
])
def test_out_of_range_fields_are_named(field: str, value: object) -> None:
    body: dict[str, object] = {"section": 2, field: value}
    with pytest.raises(ValidationError) as info:
        TrialSpec.model_validate(body)
    assert [e["loc"][0] for e in info.value.errors()] == [field]


def test_max_steps_must_be_a_multiple_of_increment() -> None:
    with pytest.raises(ValidationError) as info:
        TrialSpec(section=1, max_steps=1000, increment=30)
    (error,) = info.value.errors()
    assert error["loc"] == ("max_steps",)
    assert "multiple of increment" in error["msg"]


def test_unknown_fields_are_refused() -> None:
    with pytest.raises(ValidationError) as info:
        TrialSpec.model_validate({"section": 1, "speed": 3})
    assert info.value.errors()[0]["loc"] == ("speed",)


def test_nan_settle_is_refused() -> None:
    with pytest.raises(ValidationError):
        TrialSpec.model_validate({"section": 1, "settle_s": float("nan")})


@given(increment=st.integers(1, 100), k=st.integers(1, 144),
       direction=st.sampled_from(["positive", "negative", "both"]))
def test_plan_goes_0_to_max_and_back(increment: int, k: int, direction: str) -> None:
    max_steps = increment * k
    if not 10 <= max_steps <= 1440:
        return
    spec = TrialSpec.model_validate({"section": 1, "increment": increment,
                                     "max_steps": max_steps, "direction": direction})
    plan = step_plan(spec)
    assert len(plan) == spec.total_rows
    for d in spec.directions:
        targets = [s.target_steps for s in plan if s.direction == d]
        assert targets == [*range(0, max_steps + 1, increment),
                           *range(max_steps - increment, -1, -increment)]


def test_default_campaign_is_the_papers_dataset() -> None:
    spec = CampaignSpec()
    trials = spec.trial_specs()
    assert len(trials) == 15
    assert [t.section for t in trials] == [1, 2, 3, 4, 5] * 3
    assert all(t.direction == "both" and t.total_rows == 578 for t in trials)


def test_campaign_validation() -> None:
    with pytest.raises(ValidationError) as info:
        CampaignSpec.model_validate({"sections": [1, 1]})
    assert info.value.errors()[0]["loc"] == ("sections",)
    with pytest.raises(ValidationError):
        CampaignSpec.model_validate({"sections": [6]})
    custom = CampaignSpec.model_validate(
        {"trials": [{"section": 2, "direction": "negative", "max_steps": 100}]})
    assert [t.section for t in custom.trial_specs()] == [2]


def test_the_default_max_steps_is_checked_against_a_given_increment() -> None:
    with pytest.raises(ValidationError) as info:
        TrialSpec(section=1, increment=7)  # 1440 is not a multiple of 7
    assert info.value.errors()[0]["loc"] == ("max_steps",)
    with pytest.raises(ValidationError):
        CampaignSpec(increment=7)
