"""Trials and campaigns: the paper's data-collection protocol as a resumable state machine."""

from cdmsense.trials.manager import SlideRequired, TrialManager
from cdmsense.trials.runner import RunnerConfig, StepTiming, TrialControl, TrialRunner
from cdmsense.trials.spec import CampaignSpec, Step, StepParams, TrialSpec, step_plan
from cdmsense.trials.states import (
    END_STATES,
    FINAL_STATES,
    TRANSITIONS,
    InvalidTransition,
    TrialState,
    next_state,
)
from cdmsense.trials.unknown import UnknownCampaign, UnknownTrial

__all__ = [
    "END_STATES",
    "FINAL_STATES",
    "TRANSITIONS",
    "CampaignSpec",
    "InvalidTransition",
    "RunnerConfig",
    "SlideRequired",
    "Step",
    "StepParams",
    "StepTiming",
    "TrialControl",
    "TrialManager",
    "TrialRunner",
    "TrialSpec",
    "TrialState",
    "UnknownCampaign",
    "UnknownTrial",
    "next_state",
    "step_plan",
]
