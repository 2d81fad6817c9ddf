"""The history's edits and logs: notes and tags on trials and campaigns, and their events."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Path, status
from fastapi.responses import Response

from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.api.store_reads import read_json
from cdmsense.service import Services
from cdmsense.trials import UnknownCampaign, UnknownTrial
from cdmsense.trials.annotation import Annotation
from cdmsense.trials.reads import read_campaign_events, read_trial_events
from cdmsense.trials.views import CampaignView, EventView, TrialView

TrialId = Annotated[int, Path(ge=1, le=2**62, description="trial id")]
CampaignId = Annotated[int, Path(ge=1, le=2**62, description="campaign id")]

ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "no access token"},
    403: {"description": "wrong access token"},
    404: {"description": "no trial or campaign with that id"},
}


def _missing(exc: LookupError) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, str(exc).strip("'\""))


def _trial_exists(services: Services, trial_id: int) -> None:
    try:
        services.trials.trial(trial_id)
    except UnknownTrial as exc:
        raise _missing(exc) from exc


def _campaign_exists(services: Services, campaign_id: int) -> None:
    try:
        services.trials.campaign(campaign_id)
    except UnknownCampaign as exc:
        raise _missing(exc) from exc


def router() -> APIRouter:
    api = APIRouter(tags=["history"], responses=ERRORS)

    @api.patch("/api/trials/{trial_id}", dependencies=[TokenDep])
    async def annotate_trial(trial_id: TrialId, body: Annotated[Annotation, Body()],
                             services: ServicesDep) -> TrialView:
        """Edit a trial's notes and tags (any state, running too: they change nothing it
        measures); the edit is logged in its events."""
        _trial_exists(services, trial_id)
        services.store.annotate_trial(trial_id, notes=body.notes, tags=body.tags)
        view = services.trials.trial_status(trial_id)
        services.hub.publish("trial.annotated", {"trial_id": trial_id, "notes": view.notes,
                                                 "tags": view.tags})
        return view

    # The event logs are read off the event loop, in the store's read pool.
    @api.get("/api/trials/{trial_id}/events", response_model=list[EventView])
    async def trial_events(trial_id: TrialId, services: ServicesDep) -> Response:
        """What happened to the trial, oldest first: created, each state change with its
        reason, operator prompts, edits of its notes and tags."""
        try:
            return await read_json(services, list[EventView], read_trial_events, trial_id)
        except UnknownTrial as exc:
            raise _missing(exc) from exc

    @api.patch("/api/campaigns/{campaign_id}", dependencies=[TokenDep])
    async def annotate_campaign(campaign_id: CampaignId, body: Annotated[Annotation, Body()],
                                services: ServicesDep) -> CampaignView:
        """Edit a campaign's notes and tags; logged in its events."""
        _campaign_exists(services, campaign_id)
        services.store.annotate_campaign(campaign_id, notes=body.notes, tags=body.tags)
        view = services.trials.campaign_status(campaign_id)
        services.hub.publish("campaign.annotated", {"campaign_id": campaign_id,
                                                    "notes": view.notes, "tags": view.tags})
        return view

    @api.get("/api/campaigns/{campaign_id}/events", response_model=list[EventView])
    async def campaign_events(campaign_id: CampaignId, services: ServicesDep) -> Response:
        """The campaign's own events, oldest first (its trials' are on each trial)."""
        try:
            return await read_json(services, list[EventView], read_campaign_events,
                                   campaign_id)
        except UnknownCampaign as exc:
            raise _missing(exc) from exc

    return api
