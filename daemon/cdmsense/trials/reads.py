"""What the API reads about trials and campaigns, built off the event loop.

The manager's answers (a trial's status, the queue, a campaign's view) combine the store's
records with what the manager knows on the loop (the running trial, the e-stop, a manual
command). :class:`LiveSnapshot` is that knowledge, taken on the loop; the functions below turn
it and the records into the same views the manager gives, so that the reads, the record building
and the views can run in a worker thread on a read connection of the store's
:class:`~cdmsense.store.read_pool.ReadPool` (``read_*`` take that connection first). The
manager's own on-loop answers go through the same pure functions: one logic, the same answers.
"""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

from cdmsense.estop import REASON_PREFIX
from cdmsense.store.db import (
    iter_rows,
    read_campaign,
    read_campaign_trials,
    read_rows,
    read_trial,
    select_campaign_events,
    select_campaigns,
    select_trial_events,
    select_trials,
)
from cdmsense.store.records import CampaignRecord, TrialRecord
from cdmsense.trials.states import Event, InvalidTransition, TrialState, next_state
from cdmsense.trials.unknown import UnknownCampaign, UnknownTrial
from cdmsense.trials.views import (
    CampaignSummary,
    CampaignView,
    EventView,
    LiveFacts,
    QueueEntry,
    QueuePlace,
    RowPayload,
    RowsPage,
    TrialView,
    campaign_summary,
    campaign_view,
    event_view,
    queue_entry,
    row_payload,
    trial_view,
    waiting_for,
)

WAITING_STATES = (TrialState.QUEUED, TrialState.PAUSED)


@dataclass(frozen=True, slots=True)
class LiveSnapshot:
    """What the manager knows beyond the store, at one moment on the loop."""

    active: int | None = None  # the running trial's id
    pause_requested: bool = False  # of the running trial
    activity: str | None = None  # of the running trial, in words
    mean_step_s: float | None = None
    unrecorded: dict[int, tuple[Event, str]] = field(default_factory=dict)
    estop_latched: bool = False
    manual: str | None = None  # the manual command (or scan) holding the queue


def stopped_by_estop(record: TrialRecord) -> bool:
    """A campaign trial the e-stop ended: the campaign runs it again when it is resumed."""
    return (record.state == TrialState.ABORTED and record.campaign_id is not None
            and (record.reason or "").startswith(REASON_PREFIX))


def live_facts(live: LiveSnapshot, record: TrialRecord) -> LiveFacts:
    """What the manager knows of a trial beyond its record."""
    unrecorded = None
    kept = live.unrecorded.get(record.id)
    if kept is not None:
        with contextlib.suppress(InvalidTransition):
            unrecorded = (next_state(record.state, kept[0]).value, kept[1])
    running = live.active == record.id
    return LiveFacts(pause_requested=running and live.pause_requested,
                     activity=live.activity if running else None,
                     mean_step_s=live.mean_step_s, unrecorded=unrecorded)


def queue_of(live: LiveSnapshot, campaigns: Iterable[CampaignRecord],
             queued_or_paused: Iterable[TrialRecord]) -> list[QueueEntry]:
    """Every trial waiting to run, in the order they would run: queued ones first, then the
    held ones (paused before they started; each needs a resume), with why they wait.
    ``queued_or_paused``: the store's trials in those states, in id order."""
    active = live.active
    paused_campaigns = {c.id for c in campaigns if c.state == TrialState.PAUSED}
    waiting = [t for t in queued_or_paused
               if t.id != active and (t.state == TrialState.QUEUED or t.started_at is None)]
    runnable = [t for t in waiting if t.state == TrialState.QUEUED
                and t.campaign_id not in paused_campaigns]
    # Positions by id: a 1000-trial campaign must not cost a million comparisons per call.
    positions = {t.id: n for n, t in enumerate(runnable, start=1)}
    held = [t for t in waiting if t.id not in positions]
    out: list[QueueEntry] = []
    for t in [*runnable, *held]:
        position = positions.get(t.id)
        why = waiting_for(t, position, paused_campaigns=paused_campaigns, active=active,
                          estop_latched=live.estop_latched, manual=live.manual)
        out.append(queue_entry(t, position, why))
    return out


def statuses_of(live: LiveSnapshot, records: list[TrialRecord],
                queue: Callable[[], list[QueueEntry]]) -> list[TrialView]:
    """Each record's status; ``queue`` is asked once, and only if one of them waits."""
    waiting = [r for r in records if r.state in WAITING_STATES]
    places = {q.id: QueuePlace(position=q.position, held=q.held, waiting_for=q.waiting_for,
                               running=live.active)
              for q in (queue() if waiting else [])}
    return [trial_view(r, live_facts(live, r), places.get(r.id)
                       if r.state in WAITING_STATES else None)
            for r in records]


def campaign_view_of(record: CampaignRecord, listed: list[TrialRecord],
                     mean_step_s: float | None) -> CampaignView:
    counted = [t for t in listed if not stopped_by_estop(t)]  # each re-run in its place
    return campaign_view(record, listed, counted, mean_step_s)


# --- reads on a connection of the read pool (in its worker threads) --------------------------

def read_queue(conn: sqlite3.Connection, live: LiveSnapshot) -> list[QueueEntry]:
    return queue_of(live, select_campaigns(conn), select_trials(conn, states=WAITING_STATES))


def read_trial_statuses(conn: sqlite3.Connection, live: LiveSnapshot, *,
                        campaign_id: int | None = None,
                        states: Iterable[str] | None = None, section: int | None = None,
                        label: str | None = None, tag: str | None = None,
                        newest_first: bool = False, limit: int | None = None,
                        offset: int = 0) -> list[TrialView]:
    """``GET /api/trials``: the trials as filtered, each with its status."""
    records = select_trials(conn, campaign_id=campaign_id, states=states, section=section,
                            label=label, tag=tag, newest_first=newest_first, limit=limit,
                            offset=offset)
    return statuses_of(live, records, lambda: read_queue(conn, live))


def _trial(conn: sqlite3.Connection, trial_id: int) -> TrialRecord:
    record = read_trial(conn, trial_id)
    if record is None:
        raise UnknownTrial(f"no trial {trial_id}")
    return record


def read_trial_status(conn: sqlite3.Connection, live: LiveSnapshot,
                      trial_id: int) -> TrialView:
    return statuses_of(live, [_trial(conn, trial_id)], lambda: read_queue(conn, live))[0]


def read_rows_page(conn: sqlite3.Connection, trial_id: int, *, offset: int,
                   limit: int) -> RowsPage:
    """``GET /api/trials/{id}/rows``: the page and the trial's row count, one snapshot."""
    record = _trial(conn, trial_id)
    found = read_rows(conn, trial_id, offset=offset, limit=limit)
    return RowsPage(trial_id=trial_id, total=record.done_rows, offset=offset,
                    rows=[row_payload(r) for r in found])


def read_rows_chunks(conn: sqlite3.Connection, trial_id: int, *, offset: int, limit: int,
                     chunk: int = 500) -> tuple[RowsPage, Iterator[list[RowPayload]]]:
    """:func:`read_rows_page` in pieces: the page without its rows, and its rows ``chunk`` at a
    time (to be consumed in the same read transaction)."""
    record = _trial(conn, trial_id)
    head = RowsPage(trial_id=trial_id, total=record.done_rows, offset=offset, rows=[])
    chunks = ([row_payload(r) for r in rows]
              for rows in iter_rows(conn, trial_id, offset=offset, limit=limit, chunk=chunk))
    return head, chunks


def read_campaign_view(conn: sqlite3.Connection, campaign_id: int,
                       mean_step_s: float | None) -> CampaignView:
    record = read_campaign(conn, campaign_id)
    if record is None:
        raise UnknownCampaign(f"no campaign {campaign_id}")
    return campaign_view_of(record, read_campaign_trials(conn, campaign_id), mean_step_s)


def read_campaign_summaries(conn: sqlite3.Connection, mean_step_s: float | None, *,
                            states: Iterable[str] | None = None, label: str | None = None,
                            tag: str | None = None,
                            newest_first: bool = False) -> list[CampaignSummary]:
    """``GET /api/campaigns``: the campaigns as filtered, each summarised."""
    found = select_campaigns(conn, states=states, label=label, tag=tag,
                             newest_first=newest_first)
    return [campaign_summary(campaign_view_of(c, read_campaign_trials(conn, c.id),
                                              mean_step_s)) for c in found]


def read_trial_events(conn: sqlite3.Connection, trial_id: int) -> list[EventView]:
    _trial(conn, trial_id)
    return [event_view(e) for e in select_trial_events(conn, trial_id)]


def read_campaign_events(conn: sqlite3.Connection, campaign_id: int) -> list[EventView]:
    if read_campaign(conn, campaign_id) is None:
        raise UnknownCampaign(f"no campaign {campaign_id}")
    return [event_view(e) for e in select_campaign_events(conn, campaign_id)]
