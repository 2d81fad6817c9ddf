"""README "bad requests get a 4xx that names the problem" and docs/reliability.md "malformed
JSON ... 422", for bytes that are not text at all, on every JSON route of the daemon's schema.

A JSON body must be UTF-8 (or UTF-16/32, which ``json.loads`` detects). A byte that is none
(``\\xff`` in a value or a field name, a Latin-1 label) was a bare ``400 There was an error
parsing the body`` on 732e151 (FastAPI's answer to a ``UnicodeDecodeError``): no field, no
cause. The e-stop is left out: its body is a note it ignores when unreadable (documented).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import pytest_asyncio
from pydantic import SecretStr

from cdmsense.config import Settings
from support.app_client import app_client

TOKEN = "malformed-input-test-token-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
NOT_TEXT = (b'{"section": 1, "label": "caf\xe9"}', b'{"sect\xffion": 1}', b"\xff\xfe\xfd")

pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def client(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[httpx.AsyncClient]:
    data: Path = tmp_path_factory.mktemp("malformed")
    settings = Settings(data_dir=data, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", web_dir=data / "web")
    async with app_client(settings) as c:
        yield c


def json_operations(schema: dict[str, Any]) -> list[tuple[str, str]]:
    out = []
    for path, item in schema["paths"].items():
        for method, op in item.items():
            content = (op.get("requestBody") or {}).get("content", {})
            if "application/json" in content and path != "/api/rig/stop":
                out.append((method.upper(), path.replace("{trial_id}", "1")
                            .replace("{campaign_id}", "1").replace("{name}", "fast")))
    return out


async def test_a_body_that_is_not_text_is_422_saying_so_on_every_json_route(
        client: httpx.AsyncClient) -> None:
    operations = json_operations((await client.get("/openapi.json")).json())
    assert len(operations) >= 12, operations  # the sweep sees the routes
    for method, path in operations:
        for body in NOT_TEXT:
            answer = await client.request(method, path, content=body, headers=AUTH)
            assert answer.status_code == 422, (method, path, body, answer.status_code,
                                               answer.text)
            detail = answer.json()["detail"]
            assert "not JSON text" in detail[0]["msg"] and "position" in detail[0]["msg"], \
                detail
    listed = (await client.get("/api/trials")).json()
    assert listed == [], listed  # nothing was created
