"""Trials: create and queue, list, inspect, pause, resume, abort; rows and CSV exports."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from itertools import chain
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query, status
from fastapi.responses import Response

from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.api.store_reads import read_json, read_rows_json
from cdmsense.estop import EStopLatched
from cdmsense.service import Services
from cdmsense.store import Layout, to_csv
from cdmsense.store.db import iter_rows
from cdmsense.store.export import spec_depth_mm
from cdmsense.trials import (
    InvalidTransition,
    SlideRequired,
    TrialManager,
    TrialSpec,
    UnknownTrial,
)
from cdmsense.trials.reads import (
    read_queue,
    read_trial_status,
    read_trial_statuses,
)
from cdmsense.trials.states import TrialState
from cdmsense.trials.views import QueueEntry, RowsPage, TrialView

TrialId = Annotated[int, Path(ge=1, le=2**62, description="trial id")]
# The history's filters (GET /api/trials and GET /api/campaigns).
StatesQuery = Annotated[list[TrialState] | None, Query(
    alias="state", max_length=7, description="only these states (repeat the parameter)")]
LabelQuery = Annotated[str | None, Query(
    max_length=200, description="only labels containing this, in any case")]
TagQuery = Annotated[str | None, Query(max_length=40, description="only those with this tag")]
OrderQuery = Annotated[Literal["oldest", "newest"], Query(description="oldest or newest first")]

TRIAL_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "no access token"},
    403: {"description": "wrong access token"},
    404: {"description": "no trial with that id"},
    409: {"description": "impossible in the trial's state, or the e-stop is latched"},
}


def refuse_on_replay(services: Services) -> None:
    """A replayed recording cannot move: a trial (or campaign) on it would never get its bend,
    so it is refused at once (409) instead of running for ever."""
    if services.replay is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, "this daemon replays a recording "
                            f"({services.replay.path.name}): a recording cannot move, so it "
                            "runs no trials; its recorded trials are rebuilt by themselves")


def trial_call_error(exc: UnknownTrial | InvalidTransition) -> HTTPException:
    if isinstance(exc, UnknownTrial):
        return HTTPException(status.HTTP_404_NOT_FOUND, str(exc).strip("'\""))
    return HTTPException(status.HTTP_409_CONFLICT, str(exc))


def _export(manager: TrialManager, trial_id: int, layout: Layout,
            depth_mm: float | None = None) -> str:
    """In a worker thread, on its own read connection: the runner's writes never wait on it.
    The rows are read a chunk at a time (the text alone lives whole: shorter collections)."""
    conn = manager.store.reader()
    try:
        return to_csv(chain.from_iterable(iter_rows(conn, trial_id)), layout, depth_mm)
    finally:
        conn.close()


def router() -> APIRouter:
    api = APIRouter(prefix="/api/trials", tags=["trials"], responses=TRIAL_ERRORS)

    @api.post("", status_code=status.HTTP_201_CREATED, dependencies=[TokenDep])
    async def create(body: TrialSpec, services: ServicesDep) -> TrialView:
        """Create a trial and queue it behind any queued before it (201 with id and state)."""
        refuse_on_replay(services)
        manager = services.trials
        try:
            record = manager.submit(body)
        except EStopLatched as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        except SlideRequired as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        return manager.trial_status(record.id)

    # The reads below run off the event loop, in the store's read pool (api/store_reads.py).
    @api.get("/queue", response_model=list[QueueEntry])
    async def queue(services: ServicesDep) -> Response:
        """The trials waiting to run, in run order (queued, then held), each with its spec,
        its `position`, `waiting_for` (why, in words) and whether it is `removable` on its own
        (`POST /api/trials/{id}/abort` removes it; a campaign's trials go with the campaign)."""
        return await read_json(services, list[QueueEntry], read_queue,
                               services.trials.live_snapshot())

    @api.get("", response_model=list[TrialView])
    async def list_trials(
        services: ServicesDep,
        states: StatesQuery = None,
        section: Annotated[int | None, Query(ge=1, le=5, description="only this section")
                           ] = None,
        label: LabelQuery = None,
        tag: TagQuery = None,
        campaign_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
        order: OrderQuery = "oldest",
        offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
        limit: Annotated[int | None, Query(ge=1, le=100_000)] = None,
    ) -> Response:
        """Every trial (oldest first, or ``order=newest``) with state, reason, progress, notes
        and tags; filtered by ``state`` (repeatable), ``section``, ``label`` (any part, any
        case), ``tag`` and ``campaign_id``; paged with ``offset`` and ``limit``."""
        return await read_json(  # the queue read once, not once a trial
            services, list[TrialView], read_trial_statuses, services.trials.live_snapshot(),
            states=states, section=section, label=label, tag=tag, campaign_id=campaign_id,
            newest_first=order == "newest", offset=offset, limit=limit)

    @api.get("/{trial_id}", response_model=TrialView)
    async def get(trial_id: TrialId, services: ServicesDep) -> Response:
        """One trial: ``state``, ``reason``, ``progress: {done, total}``, ``eta_s``, spec."""
        try:
            return await read_json(services, TrialView, read_trial_status,
                                   services.trials.live_snapshot(), trial_id)
        except UnknownTrial as exc:
            raise trial_call_error(exc) from exc

    def control(name: Literal["pause", "resume", "abort"]) -> Any:
        actions: dict[str, Callable[[TrialManager, int], object]] = {
            "pause": TrialManager.pause, "resume": TrialManager.resume,
            "abort": lambda manager, trial_id: manager.abort(trial_id)}

        async def act(trial_id: TrialId, services: ServicesDep) -> TrialView:
            manager = services.trials
            try:
                actions[name](manager, trial_id)
                return manager.trial_status(trial_id)
            except (UnknownTrial, InvalidTransition) as exc:
                raise trial_call_error(exc) from exc
            except EStopLatched as exc:
                raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc

        act.__name__ = name
        return act

    api.post("/{trial_id}/pause", dependencies=[TokenDep],
             summary="Pause at the next step boundary")(control("pause"))
    api.post("/{trial_id}/resume", dependencies=[TokenDep],
             summary="Resume a paused trial, release a held one, or requeue an interrupted one"
             )(control("resume"))
    api.post("/{trial_id}/abort", dependencies=[TokenDep],
             summary="Abort: the trial ends aborted (actuators back to 0); a waiting one "
                     "leaves the queue")(control("abort"))

    @api.get("/{trial_id}/rows", response_model=RowsPage)
    async def rows(
        trial_id: TrialId,
        services: ServicesDep,
        offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
        limit: Annotated[int, Query(ge=1, le=100_000)] = 10_000,
    ) -> Response:
        """The committed rows in index order (NaN as null; ``joints_mm`` null without truth)."""
        try:
            return await read_rows_json(services, trial_id, offset=offset, limit=limit)
        except UnknownTrial as exc:
            raise trial_call_error(exc) from exc

    @api.get("/{trial_id}/csv", response_class=Response,
             responses={200: {"content": {"text/csv": {}}}})
    async def csv(
        trial_id: TrialId,
        services: ServicesDep,
        layout: Annotated[Literal["paper", "full"], Query(
            description="paper: exactly E_L,E_R,R_L,R_R,x1..y5; full: every column")] = "paper",
    ) -> Response:
        """The trial's rows as CSV (a header line, then one line per row)."""
        manager = services.trials
        try:
            record = manager.trial(trial_id)
        except UnknownTrial as exc:
            raise trial_call_error(exc) from exc
        text = await asyncio.to_thread(_export, manager, trial_id, layout,
                                       spec_depth_mm(record.spec))
        return Response(text, media_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="trial-{trial_id}-{layout}.csv"'})

    return api
