"""Every state-changing route of the daemon's own schema refuses an oversized body with 413.

The routes come from the app's OpenAPI schema, so a route added later (scan, models, HOME, ...)
is covered without anyone listing it. A JSON body over 256 kB (the largest JSON limit, that of
``POST /api/campaigns``) is refused by size before anything parses it, announced or streamed;
the e-stop alone takes any body and stops (its body is only a note).
"""

from __future__ import annotations

import re
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from support.app_client import app_client

TOKEN = "body-sweep-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
BIG = b'{"label": "' + b"x" * (300 * 1024) + b'"}'
ESTOP = ("POST", "/api/rig/stop")


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", web_dir=tmp_path / "web")  # the default limits
    async with app_client(settings) as c:
        yield c


async def test_every_state_change_refuses_an_oversized_body(client: httpx.AsyncClient) -> None:
    schema = (await client.get("/openapi.json")).json()
    routes = [(method.upper(), re.sub(r"\{[^}]+\}", "1", path))
              for path, item in schema["paths"].items() for method in item
              if method in ("post", "put", "patch", "delete")]
    assert {("POST", "/api/scan/start"), ("POST", "/api/models"), ("POST", "/api/rig/home"),
            ESTOP} <= set(routes), routes

    async def streamed() -> AsyncIterator[bytes]:  # no Content-Length: counted as it comes
        for start in range(0, len(BIG), 64 * 1024):
            yield BIG[start:start + 64 * 1024]

    for method, path in routes:
        if (method, path) == ESTOP:
            continue
        for content in (BIG, streamed()):
            answer = await client.request(method, path, content=content, headers=AUTH)
            assert answer.status_code == 413, (method, path, answer.status_code,
                                               answer.text[:200])
            assert "limit" in answer.json()["detail"]
    # Nothing was created by any of them.
    assert (await client.get("/api/trials")).json() == []
    assert (await client.get("/api/campaigns")).json() == []
    stopped = await client.post("/api/rig/stop", content=BIG, headers=AUTH)
    assert stopped.status_code in (200, 503), stopped.text  # no rig here: latched, not sent
    assert (await client.get("/api/status")).json()["estop"]["state"] == "estopped"
