"""GET /api/models and POST /api/models/{name}/activate on the daemon's own app and services
(the rig an in-process twin)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from support.onnx_models import ModelFactory
from support.twin import running_app

TOKEN = "models-test-token-0123456789"


@pytest.fixture
async def client(make_model: ModelFactory, tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    make_model("fast")
    make_model("paper")
    make_model("broken").with_suffix(".json").write_text("{")
    settings = Settings(data_dir=tmp_path / "data", models_dir=tmp_path, rig="sim",
                        camera="none", token=SecretStr(TOKEN), web_dir=tmp_path / "web")
    async with running_app(settings, connect=False) as daemon:
        yield daemon.client


async def test_list_models(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/models")
    assert r.status_code == 200
    body = r.json()
    assert body["active"] == "fast" and body["estimator"]["budget_us"] == 1000.0
    names = {m["name"]: m for m in body["models"]}
    assert set(names) == {"fast", "paper", "broken"}
    assert names["broken"]["ok"] is False and "JSON" in names["broken"]["error"]


async def test_activate_needs_the_token_and_switches(client: httpx.AsyncClient) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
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
