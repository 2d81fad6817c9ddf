"""GET /api/models and POST /api/models/{name}/activate on a bare app with the router."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import httpx
import pytest
from fastapi import FastAPI

from cdmsense.api import models as models_api
from cdmsense.estimator import Estimator

from .conftest import ModelFactory

TOKEN = "t0ken"


@pytest.fixture
def app(make_model: ModelFactory, tmp_path: Path) -> FastAPI:
    make_model("fast")
    make_model("paper")
    make_model("broken").with_suffix(".json").write_text("{")
    app = FastAPI()
    app.include_router(models_api.router())
    app.state.services = SimpleNamespace(estimator=Estimator([tmp_path]))
    app.state.token = TOKEN
    return app


async def _client(app: FastAPI) -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test")


async def test_list_models(app: FastAPI) -> None:
    async with await _client(app) as client:
        r = await client.get("/api/models")
    assert r.status_code == 200
    body = r.json()
    assert body["active"] == "fast" and body["estimator"]["budget_us"] == 1000.0
    names = {m["name"]: m for m in body["models"]}
    assert set(names) == {"fast", "paper", "broken"}
    assert names["broken"]["ok"] is False and "JSON" in names["broken"]["error"]


async def test_activate_needs_the_token_and_switches(app: FastAPI) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    async with await _client(app) as client:
        assert (await client.post("/api/models/paper/activate")).status_code == 401
        assert (await client.post("/api/models/paper/activate",
                                  headers={"Authorization": "Bearer no"})).status_code == 403
        r = await client.post("/api/models/paper/activate", headers=auth)
        assert r.status_code == 200 and r.json()["active"] == "paper"
        r = await client.post("/api/models/nope/activate", headers=auth)
        assert r.status_code == 404 and "nope" in r.json()["detail"]
        r = await client.post("/api/models/broken/activate", headers=auth)
        assert r.status_code == 409 and "sidecar" in r.json()["detail"]
        assert (await client.get("/api/models")).json()["active"] == "paper"
