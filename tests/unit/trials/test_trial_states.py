"""The written transition table."""

from __future__ import annotations

import pytest

from cdmsense.trials.states import (
    END_STATES,
    FINAL_STATES,
    TRANSITIONS,
    InvalidTransition,
    TrialState,
    can,
    next_state,
)

S = TrialState


def test_the_documented_table() -> None:
    assert next_state("queued", "start") is S.RUNNING
    assert next_state("running", "pause") is S.PAUSED
    assert next_state("running", "link_lost") is S.PAUSED
    assert next_state("paused", "resume") is S.RUNNING
    assert next_state("running", "complete") is S.COMPLETED
    assert next_state("running", "abort") is S.ABORTED
    assert next_state("paused", "abort") is S.ABORTED
    assert next_state("running", "fail") is S.FAILED
    assert next_state("running", "interrupt") is S.INTERRUPTED
    assert next_state("interrupted", "requeue") is S.QUEUED


@pytest.mark.parametrize("state", sorted(FINAL_STATES))
def test_final_states_have_no_way_out(state: TrialState) -> None:
    assert not [e for (s, e) in TRANSITIONS if s == state]
    with pytest.raises(InvalidTransition, match="final"):
        next_state(state, "resume")


def test_impossible_transitions_say_what_is_possible() -> None:
    with pytest.raises(InvalidTransition) as info:
        next_state("queued", "complete", "trial 3")
    assert "cannot complete trial 3: it is queued" in str(info.value)
    assert "start" in str(info.value)
    assert not can("paused", "complete")
    assert not can("queued", "pause")


def test_every_state_is_reachable_from_queued_and_every_live_state_can_end() -> None:
    seen = {S.QUEUED}
    frontier = [S.QUEUED]
    while frontier:
        state = frontier.pop()
        for (src, _), dst in TRANSITIONS.items():
            if src == state and dst not in seen:
                seen.add(dst)
                frontier.append(dst)
    assert seen == set(S)
    for state in set(S) - END_STATES:
        assert any(src == state and dst in END_STATES for (src, _), dst in TRANSITIONS.items())


def test_the_module_docstring_table_is_the_table() -> None:
    import cdmsense.trials.states as states

    doc = states.__doc__ or ""
    written = set()
    doc = doc.split("Campaigns use")[0]
    for line in doc.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] in set(S) and parts[2] in set(S):
            written.add((S(parts[0]), parts[1], S(parts[2])))
    assert written == {(src, event, dst) for (src, event), dst in TRANSITIONS.items()}


def test_campaigns_can_also_be_held_while_queued() -> None:
    from cdmsense.trials.states import CAMPAIGN_TRANSITIONS

    assert next_state("queued", "pause", "campaign 1", CAMPAIGN_TRANSITIONS) is S.PAUSED
    assert next_state("paused", "requeue", "campaign 1", CAMPAIGN_TRANSITIONS) is S.QUEUED
    assert not can("queued", "pause")  # trials cannot
