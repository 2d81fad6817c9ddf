"""The records the store keeps: frozen, slotted dataclasses with units in their names."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

Phase = Literal["bend", "straighten"]
RowDirection = Literal["positive", "negative"]

JOINTS = 5

# Row flags, kept as short words so a CSV reader can split them on "|".
FLAG_NO_CAMERA = "no_camera"  # no camera attached: the row has no ground truth
FLAG_CAMERA_PREFIX = "camera:"  # the camera answered but flagged its frames (reason follows)
FLAG_FEW_SAMPLES = "few_samples"  # fewer serial samples than asked for were averaged
FLAG_ESTOP_SEEN = "estop_flag"  # a sample in the window carried the e-stop bit


def _nan() -> float:
    return math.nan


@dataclass(frozen=True, slots=True)
class TrialRow:
    """One step of a trial: averaged serial readings and averaged camera joints.

    ``joints_mm`` holds the (x, y) of joints 1..5 in the tool frame, or is ``None`` when the row
    has no ground truth (no camera, or every frame flagged); ``flags`` says why.
    """

    trial_id: int
    index: int
    phase: Phase
    direction: RowDirection
    commanded_steps: int
    t_s: float
    e_l_mm: float
    e_r_mm: float
    r_l: float
    r_r: float
    n_samples: int
    e_l_sd_mm: float
    e_r_sd_mm: float
    r_l_sd: float
    r_r_sd: float
    joints_mm: tuple[tuple[float, float], ...] | None = None
    joint_sd_mm: tuple[float, ...] | None = None
    n_frames: int = 0
    flags: tuple[str, ...] = ()
    wall_time_s: float = field(default_factory=_nan)

    def __post_init__(self) -> None:
        if self.joints_mm is not None and len(self.joints_mm) != JOINTS:
            raise ValueError(f"a row holds {JOINTS} joints, got {len(self.joints_mm)}")
        if self.joint_sd_mm is not None and len(self.joint_sd_mm) != JOINTS:
            raise ValueError(f"a row holds {JOINTS} joint spreads, got {len(self.joint_sd_mm)}")

    @property
    def has_ground_truth(self) -> bool:
        return self.joints_mm is not None


@dataclass(frozen=True, slots=True)
class TrialRecord:
    """A trial as the store knows it (its spec stays a JSON-ready dict here)."""

    id: int
    state: str
    reason: str
    spec: dict[str, Any]
    section: int
    direction: str
    label: str
    total_rows: int
    done_rows: int
    created_at: float
    started_at: float | None = None
    ended_at: float | None = None
    campaign_id: int | None = None
    campaign_pos: int | None = None
    rig: dict[str, Any] | None = None
    notes: str = ""
    tags: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class CampaignRecord:
    """A campaign as the store knows it; its trials carry its id."""

    id: int
    state: str
    reason: str
    spec: dict[str, Any]
    label: str
    created_at: float
    started_at: float | None = None
    ended_at: float | None = None
    identity: dict[str, Any] | None = None
    notes: str = ""
    tags: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class EventRecord:
    """Something that happened to a trial or a campaign (a state change, an annotation)."""

    id: int
    t: float
    kind: str
    detail: str
    trial_id: int | None = None
    campaign_id: int | None = None


@dataclass(frozen=True, slots=True)
class TrialDraft:
    """A trial about to be created (a campaign's, all written at once): its spec as JSON and
    the columns taken from it."""

    spec: dict[str, Any]
    section: int
    direction: str
    label: str
    total_rows: int
