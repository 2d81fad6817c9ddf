"""The reads moved off the event loop answer the same bytes as the routes did on the loop.

A reference app serves the routes as they were (the manager's and the store's on-loop calls,
FastAPI encoding the answer); the daemon's app serves them from the read pool. Both read one
store: a 1000-trial campaign (one trial aborted), a long trial with notes, tags and rows, and
each route, with filters, pages and unknown ids, must give the same status and the same bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import httpx
from fastapi import FastAPI, HTTPException, Query
from pydantic import SecretStr

from cdmsense.api.app import create_app
from cdmsense.compose import build_services
from cdmsense.config import Settings
from cdmsense.service import Services
from cdmsense.trials import CampaignSpec, TrialSpec, UnknownCampaign, UnknownTrial
from cdmsense.trials.states import TrialState
from cdmsense.trials.views import (
    CampaignSummary,
    CampaignView,
    EventView,
    QueueEntry,
    RowsPage,
    TrialView,
    campaign_summary,
    event_view,
    row_payload,
)
from support.rows import make_row

TOKEN = "reads-same-answers-token-0123456789"


def on_loop_app(services: Services) -> FastAPI:
    """The read routes as they answered on the loop (c9737a6), for comparison."""
    app = FastAPI()
    manager = services.trials

    @app.get("/api/trials/queue")
    async def queue() -> list[QueueEntry]:
        return manager.queue()

    @app.get("/api/trials")
    async def trials(states: Annotated[list[TrialState] | None, Query(alias="state")] = None,
                     section: int | None = None, label: str | None = None,
                     tag: str | None = None, campaign_id: int | None = None,
                     order: str = "oldest", offset: int = 0,
                     limit: int | None = None) -> list[TrialView]:
        found = manager.store.trials(states=states, section=section, label=label, tag=tag,
                                     campaign_id=campaign_id, newest_first=order == "newest",
                                     offset=offset, limit=limit)
        return manager.trial_statuses(found)

    @app.get("/api/trials/{trial_id}")
    async def trial(trial_id: int) -> TrialView:
        try:
            return manager.trial_status(trial_id)
        except UnknownTrial as exc:
            raise HTTPException(404, str(exc).strip("'\"")) from exc

    @app.get("/api/trials/{trial_id}/rows")
    async def rows(trial_id: int, offset: int = 0, limit: int = 10_000) -> RowsPage:
        try:
            record = manager.trial(trial_id)
        except UnknownTrial as exc:
            raise HTTPException(404, str(exc).strip("'\"")) from exc
        found = manager.store.rows(trial_id, offset=offset, limit=limit)
        return RowsPage(trial_id=trial_id, total=record.done_rows, offset=offset,
                        rows=[row_payload(r) for r in found])

    @app.get("/api/trials/{trial_id}/events")
    async def trial_events(trial_id: int) -> list[EventView]:
        try:
            manager.trial(trial_id)
        except UnknownTrial as exc:
            raise HTTPException(404, str(exc).strip("'\"")) from exc
        return [event_view(e) for e in services.store.trial_events(trial_id)]

    @app.get("/api/campaigns")
    async def campaigns(order: str = "oldest", label: str | None = None
                        ) -> list[CampaignSummary]:
        found = manager.store.campaigns(label=label, newest_first=order == "newest")
        return [campaign_summary(manager.campaign_status(c.id)) for c in found]

    @app.get("/api/campaigns/{campaign_id}")
    async def campaign(campaign_id: int) -> CampaignView:
        try:
            return manager.campaign_status(campaign_id)
        except UnknownCampaign as exc:
            raise HTTPException(404, str(exc).strip("'\"")) from exc

    @app.get("/api/campaigns/{campaign_id}/events")
    async def campaign_events(campaign_id: int) -> list[EventView]:
        try:
            manager.campaign(campaign_id)
        except UnknownCampaign as exc:
            raise HTTPException(404, str(exc).strip("'\"")) from exc
        return [event_view(e) for e in services.store.campaign_events(campaign_id)]

    return app


async def test_the_reads_off_the_loop_answer_what_the_loop_answered(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    services = build_services(settings)  # no lifespan: the queue stays put
    try:
        manager = services.trials
        campaign = manager.submit_campaign(CampaignSpec(
            label="big", depths=[10.0 + i for i in range(50)], repeats=20))
        trial_ids = [t.id for t in services.store.trials(campaign_id=campaign.id)]
        manager.abort(trial_ids[3])
        long = manager.submit(TrialSpec(section=2, label="long one"))
        for i in range(1200):
            services.store.insert_row(make_row(long.id, i, truth=i % 5 != 0))
        services.store.annotate_trial(long.id, notes="a note", tags=["x", "y"])
        services.store.annotate_campaign(campaign.id, tags=["big"])
        urls = [
            "/api/trials/queue", "/api/trials", "/api/trials?limit=100&offset=20",
            "/api/trials?order=newest&state=queued&state=aborted", "/api/trials?section=3",
            "/api/trials?label=D1&tag=x", f"/api/trials?campaign_id={campaign.id}&limit=9",
            f"/api/trials/{trial_ids[500]}", f"/api/trials/{trial_ids[3]}",
            f"/api/trials/{long.id}",
            "/api/trials/999999", f"/api/trials/{long.id}/rows",
            f"/api/trials/{long.id}/rows?offset=1190&limit=50",
            f"/api/trials/{long.id}/rows?offset=5000", "/api/trials/999999/rows",
            f"/api/trials/{trial_ids[3]}/events", f"/api/trials/{long.id}/events",
            "/api/trials/999999/events", "/api/campaigns", "/api/campaigns?order=newest",
            "/api/campaigns?label=nothing", f"/api/campaigns/{campaign.id}", "/api/campaigns/999",
            f"/api/campaigns/{campaign.id}/events", "/api/campaigns/999/events",
        ]
        async with httpx.AsyncClient(transport=httpx.ASGITransport(
                    app=create_app(settings, services)), base_url="http://127.0.0.1") as daemon, \
                httpx.AsyncClient(transport=httpx.ASGITransport(app=on_loop_app(services)),
                                  base_url="http://127.0.0.1") as reference:
            for url in urls:
                got, want = await daemon.get(url), await reference.get(url)
                assert got.status_code == want.status_code, (url, got.text, want.text)
                if want.status_code == 200:
                    assert got.content == want.content, url
                    assert got.headers["content-type"] == want.headers["content-type"], url
                else:
                    assert got.json() == want.json(), url
    finally:
        services.store.close()
