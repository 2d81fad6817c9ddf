"""Campaigns: whole datasets (default: the paper's 5 sections x 3 repeats), and their archive."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, HTTPException, Path, status
from fastapi.responses import FileResponse, Response

from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.api.state import ApiStateDep
from cdmsense.api.store_reads import read_json
from cdmsense.api.trials import LabelQuery, OrderQuery, StatesQuery, TagQuery, refuse_on_replay
from cdmsense.estop import EStopLatched
from cdmsense.trials import (
    CampaignSpec,
    InvalidTransition,
    SlideRequired,
    TrialManager,
    UnknownCampaign,
)
from cdmsense.trials.archive import download_name
from cdmsense.trials.plan import CampaignPlan, campaign_plan
from cdmsense.trials.reads import read_campaign_summaries, read_campaign_view
from cdmsense.trials.views import CampaignSummary, CampaignView

CampaignId = Annotated[int, Path(ge=1, le=2**62, description="campaign id")]

CAMPAIGN_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "no access token"},
    403: {"description": "wrong access token"},
    404: {"description": "no campaign with that id"},
    409: {"description": "impossible in the campaign's state, or the e-stop is latched"},
}


def _error(exc: UnknownCampaign | InvalidTransition) -> HTTPException:
    if isinstance(exc, UnknownCampaign):
        return HTTPException(status.HTTP_404_NOT_FOUND, str(exc).strip("'\""))
    return HTTPException(status.HTTP_409_CONFLICT, str(exc))


def router() -> APIRouter:
    api = APIRouter(prefix="/api/campaigns", tags=["campaigns"], responses=CAMPAIGN_ERRORS)

    @api.post("", status_code=status.HTTP_201_CREATED, dependencies=[TokenDep])
    async def create(services: ServicesDep,
                     body: Annotated[CampaignSpec | None, Body()] = None) -> CampaignView:
        """Queue a campaign; without a body, the paper's dataset (15 trials, both directions)."""
        refuse_on_replay(services)
        manager = services.trials
        try:
            # Off the loop: a 1000-trial campaign is expanded and written in worker threads.
            return await manager.create_campaign(body or CampaignSpec())
        except EStopLatched as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        except SlideRequired as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc

    # A POST like every other, so it takes the token like every other (the dashboard's cookie).
    @api.post("/plan", dependencies=[TokenDep],
              responses={422: {"description": "the spec is invalid"}})
    async def plan(services: ServicesDep,
                   body: Annotated[CampaignSpec | None, Body()] = None) -> CampaignPlan:
        """What a campaign spec would run (trials, rows) and how long it would take: the
        recent steps' measured time plus the spec's settle, or the spec alone before any step
        ran. Changes nothing."""
        return campaign_plan(body or CampaignSpec(), list(services.trials.runner.timings),
                             sample_rate_hz=services.settings.sample_rate_hz)

    # The reads below run off the event loop, in the store's read pool (api/store_reads.py).
    @api.get("", response_model=list[CampaignSummary])
    async def list_campaigns(services: ServicesDep, states: StatesQuery = None,
                             label: LabelQuery = None, tag: TagQuery = None,
                             order: OrderQuery = "oldest") -> Response:
        """Every campaign (oldest first, or ``order=newest``), filtered by ``state``
        (repeatable), ``label`` (any part, any case) and ``tag``."""
        return await read_json(services, list[CampaignSummary], read_campaign_summaries,
                               services.trials.runner.mean_step_s, states=states, label=label,
                               tag=tag, newest_first=order == "newest")

    @api.get("/{campaign_id}", response_model=CampaignView)
    async def get(campaign_id: CampaignId, services: ServicesDep) -> Response:
        """State, reason, progress (trials and rows), ETA, and each trial's state."""
        try:
            return await read_json(services, CampaignView, read_campaign_view, campaign_id,
                                   services.trials.runner.mean_step_s)
        except UnknownCampaign as exc:
            raise _error(exc) from exc

    def control(name: Literal["pause", "resume", "abort"]) -> Any:
        actions: dict[str, Callable[[TrialManager, int], object]] = {
            "pause": TrialManager.pause_campaign, "resume": TrialManager.resume_campaign,
            "abort": lambda manager, campaign_id: manager.abort_campaign(campaign_id)}

        async def act(campaign_id: CampaignId, services: ServicesDep) -> CampaignView:
            manager = services.trials
            try:
                actions[name](manager, campaign_id)
                return manager.campaign_status(campaign_id)
            except (UnknownCampaign, InvalidTransition) as exc:
                raise _error(exc) from exc
            except EStopLatched as exc:
                raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc

        act.__name__ = f"{name}_campaign"
        return act

    api.post("/{campaign_id}/pause", dependencies=[TokenDep],
             summary="Pause the running trial at a step boundary; start no more")(
        control("pause"))
    api.post("/{campaign_id}/resume", dependencies=[TokenDep],
             summary="Resume a paused campaign, or requeue an interrupted one")(
        control("resume"))
    api.post("/{campaign_id}/abort", dependencies=[TokenDep],
             summary="Abort the running trial and every queued one")(control("abort"))

    @api.get("/{campaign_id}/archive", response_class=FileResponse,
             responses={200: {"content": {"application/zip": {}}}})
    async def archive(campaign_id: CampaignId, state: ApiStateDep) -> FileResponse:
        """A zip: paper/*.csv (14 columns), full/*.csv and manifest.json with sha256 hashes.

        Built once for each state of the campaign's data and served from that finished file:
        downloads at the same time get the same bytes; a running campaign's archive is a
        snapshot of the rows committed when its build began."""
        try:
            record = state.services.trials.campaign(campaign_id)
        except UnknownCampaign as exc:
            raise _error(exc) from exc
        path = await state.archives.get(campaign_id)
        return FileResponse(path, media_type="application/zip",
                            filename=download_name(record))

    return api
