"""Trials, campaigns, the queue and rows as the REST API shows them: pydantic models built from
the store's records and what the manager knows of the running trial (:class:`LiveFacts`).

Pure: nothing here reads the store or changes a state; the manager hands in what it knows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, Field
from typing_extensions import TypedDict

from cdmsense.store.records import CampaignRecord, EventRecord, TrialRecord, TrialRow
from cdmsense.trials.states import END_STATES, FINAL_STATES, TrialState

SPEC_SUMMARY = ("max_steps", "increment", "settle_s", "samples_per_step", "frames_per_step")


class Progress(BaseModel):
    done: int = Field(description="rows committed")
    total: int = Field(description="rows planned")


class QueuePlace(BaseModel):
    position: int | None = Field(description="1 runs next; null for a held trial")
    held: bool
    waiting_for: str = Field(description="why it waits, in words")
    running: int | None = Field(description="the trial running now, if any")


class TrialView(BaseModel):
    """One trial: state, reason, progress, ETA (s), spec, and where it waits if it does."""

    id: int
    state: str
    reason: str
    label: str
    section: int
    direction: str
    progress: Progress
    eta_s: float | None = Field(description="seconds left at the recent step time")
    pause_requested: bool
    activity: str | None = Field(description="what the running trial does now, in words")
    campaign_id: int | None
    spec: dict[str, Any]
    rig: dict[str, Any] | None = Field(description="the rig's HELLO when the trial started")
    created_at: float
    started_at: float | None
    ended_at: float | None
    queue: QueuePlace | None = None
    notes: str = Field(default="", description="the operator's notes (PATCH to edit)")
    tags: list[str] = Field(default_factory=list, description="the operator's tags")


class QueueEntry(BaseModel):
    """A trial waiting to run (``GET /api/trials/queue``)."""

    id: int
    state: str
    held: bool = Field(description="paused before it started: it needs a resume")
    position: int | None = Field(description="1 runs next; null for a held trial")
    waiting_for: str
    label: str
    section: int
    direction: str
    total_rows: int
    campaign_id: int | None
    removable: bool = Field(description="abort removes it on its own (not a campaign's)")
    spec: dict[str, Any]


class CampaignProgress(BaseModel):
    trials_done: int
    trials_total: int
    done: int = Field(description="rows committed over its trials")
    total: int = Field(description="rows planned over its trials")


class CampaignTrial(BaseModel):
    id: int
    state: str
    reason: str
    section: int
    direction: str
    label: str
    progress: Progress


class CampaignSummary(BaseModel):
    """A campaign in ``GET /api/campaigns``."""

    id: int
    state: str
    reason: str
    label: str
    progress: CampaignProgress
    eta_s: float | None
    current_trial: int | None
    created_at: float
    notes: str = Field(default="", description="the operator's notes (PATCH to edit)")
    tags: list[str] = Field(default_factory=list, description="the operator's tags")


class CampaignView(CampaignSummary):
    """One campaign: its summary, each of its trials, its spec and the rig's identity."""

    trials: list[CampaignTrial]
    spec: dict[str, Any]
    identity: dict[str, Any] | None
    started_at: float | None
    ended_at: float | None


@dataclass(frozen=True, slots=True)
class LiveFacts:
    """What the manager knows of a trial beyond its record."""

    pause_requested: bool = False
    activity: str | None = None
    mean_step_s: float | None = None  # real seconds per step, recently
    unrecorded: tuple[str, str] | None = None  # (state, reason) of an end not yet stored


def _eta(mean_step_s: float | None, remaining: int, state: str) -> float | None:
    if mean_step_s is None or TrialState(state) in END_STATES:
        return None
    return round(mean_step_s * remaining, 3)


def trial_view(record: TrialRecord, live: LiveFacts,
               queue: QueuePlace | None = None) -> TrialView:
    state, reason = record.state, record.reason
    if live.unrecorded is not None and TrialState(state) not in END_STATES:
        state, why = live.unrecorded
        reason = f"{why} (not stored yet: the store cannot write; retried every second)"
    return TrialView(
        id=record.id, state=state, reason=reason, label=record.label, section=record.section,
        direction=record.direction,
        progress=Progress(done=record.done_rows, total=record.total_rows),
        eta_s=_eta(live.mean_step_s, record.total_rows - record.done_rows, state),
        pause_requested=live.pause_requested, activity=live.activity,
        campaign_id=record.campaign_id, spec=record.spec, rig=record.rig,
        created_at=record.created_at, started_at=record.started_at,
        ended_at=record.ended_at, queue=queue, notes=record.notes, tags=list(record.tags))


def queue_entry(record: TrialRecord, position: int | None, waiting_for: str) -> QueueEntry:
    return QueueEntry(
        id=record.id, state=record.state, held=record.state == TrialState.PAUSED,
        position=position, waiting_for=waiting_for, label=record.label,
        section=record.section, direction=record.direction, total_rows=record.total_rows,
        campaign_id=record.campaign_id, removable=record.campaign_id is None,
        spec={k: record.spec.get(k) for k in SPEC_SUMMARY})


def waiting_for(record: TrialRecord, position: int | None, *, paused_campaigns: set[int],
                active: int | None, estop_latched: bool, manual: str | None = None) -> str:
    """Why a waiting trial waits, in words (the queue's ``waiting_for``); ``manual``: the
    manual command (or the scan mode) that holds the queue now, if any."""
    if record.state == TrialState.PAUSED:
        # The full reason (who stopped, when) is on the trial; the queue says it short.
        return ("held by the e-stop: resume it to run it"
                if (record.reason or "").startswith("held by the e-stop")
                else record.reason or "held: resume it to run it")
    if record.campaign_id in paused_campaigns:
        return f"campaign {record.campaign_id} is paused: resume the campaign"
    if estop_latched:
        return "the e-stop is latched"
    if manual is not None and active is None:
        # A scan holds the rig until stopped: "starting now" would be a promise it breaks.
        return ("behind the scan mode, which holds the rig until it ends (POST /api/scan/stop)"
                if manual.endswith(" scan") else f"behind the manual command {manual} in "
                "progress")
    if active is not None:
        return f"behind trial {active} (running)" + (
            f" and {position - 1} queued before it" if position and position > 1 else "")
    if position == 1:
        return "starting now"
    return f"behind {(position or 1) - 1} queued trial(s)"


def campaign_view(record: CampaignRecord, listed: list[TrialRecord],
                  counted: list[TrialRecord], mean_step_s: float | None) -> CampaignView:
    """``listed``: every trial of the campaign; ``counted``: those its progress counts (a
    trial the e-stop stopped is counted through its re-run)."""
    remaining = sum(t.total_rows - t.done_rows for t in counted
                    if TrialState(t.state) not in FINAL_STATES)
    current = next((t.id for t in counted
                    if t.state in (TrialState.RUNNING, TrialState.PAUSED)), None)
    return CampaignView(
        id=record.id, state=record.state, reason=record.reason, label=record.label,
        progress=CampaignProgress(
            trials_done=sum(t.state == TrialState.COMPLETED for t in counted),
            trials_total=len(counted), done=sum(t.done_rows for t in counted),
            total=sum(t.total_rows for t in counted)),
        eta_s=_eta(mean_step_s, remaining, record.state), current_trial=current,
        trials=[CampaignTrial(id=t.id, state=t.state, reason=t.reason, section=t.section,
                              direction=t.direction, label=t.label,
                              progress=Progress(done=t.done_rows, total=t.total_rows))
                for t in listed],
        spec=record.spec, identity=record.identity, created_at=record.created_at,
        started_at=record.started_at, ended_at=record.ended_at, notes=record.notes,
        tags=list(record.tags))


class EventView(BaseModel):
    """Something that happened to a trial or campaign: ``t`` (Unix time, s), ``kind``
    (``created``, ``state``, ``annotated``, ``prompt``), ``detail`` in words."""

    id: int
    t: float
    kind: str
    detail: str
    trial_id: int | None
    campaign_id: int | None


def event_view(record: EventRecord) -> EventView:
    return EventView(id=record.id, t=record.t, kind=record.kind, detail=record.detail,
                     trial_id=record.trial_id, campaign_id=record.campaign_id)


def campaign_summary(view: CampaignView) -> CampaignSummary:
    fields = set(CampaignSummary.model_fields)
    return CampaignSummary.model_validate(view.model_dump(include=fields))


class RowPayload(TypedDict):
    """A row as JSON (NaN as null), in ``trial.row`` events and ``GET /api/trials/{id}/rows``."""

    trial_id: int
    index: int
    phase: str
    direction: str
    commanded_steps: int
    t_s: float
    wall_time_s: float | None
    E_L: float | None
    E_R: float | None
    R_L: float | None
    R_R: float | None
    joints_mm: list[list[float | None]] | None
    n_samples: int
    E_L_sd: float | None
    E_R_sd: float | None
    R_L_sd: float | None
    R_R_sd: float | None
    n_frames: int
    joint_sd_mm: list[float | None] | None
    flags: list[str]


def _num(value: float) -> float | None:
    return None if math.isnan(value) else value


def row_payload(row: TrialRow) -> RowPayload:
    """A row as JSON (NaN becomes null)."""
    return {
        "trial_id": row.trial_id, "index": row.index, "phase": row.phase,
        "direction": row.direction, "commanded_steps": row.commanded_steps, "t_s": row.t_s,
        "wall_time_s": _num(row.wall_time_s),
        "E_L": _num(row.e_l_mm), "E_R": _num(row.e_r_mm), "R_L": _num(row.r_l),
        "R_R": _num(row.r_r),
        "joints_mm": None if row.joints_mm is None else [
            [_num(x), _num(y)] for x, y in row.joints_mm],
        "n_samples": row.n_samples, "E_L_sd": _num(row.e_l_sd_mm), "E_R_sd": _num(row.e_r_sd_mm),
        "R_L_sd": _num(row.r_l_sd), "R_R_sd": _num(row.r_r_sd), "n_frames": row.n_frames,
        "joint_sd_mm": None if row.joint_sd_mm is None else [_num(v) for v in row.joint_sd_mm],
        "flags": list(row.flags),
    }


class RowsPage(BaseModel):
    trial_id: int
    total: int = Field(description="rows committed")
    offset: int
    rows: list[RowPayload]
