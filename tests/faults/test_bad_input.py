"""Bad input the fuzzing does not aim at on purpose: oversized bodies, NaN and infinities,
negative and huge numbers, unknown fields. Each gets a 4xx that says what was wrong, never a 500.

The app is the real one from the factory (``create_app`` over ``build_services``) with a small
body limit; the rig is a device path that does not exist, which no validation needs.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.api.app import create_app
from cdmsense.compose import build_services
from cdmsense.config import Settings

TOKEN = "bad-input-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
LIMIT = 4096


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", max_body_bytes=LIMIT, web_dir=tmp_path / "web")
    services = build_services(settings)
    app = create_app(settings, services)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                 base_url="http://127.0.0.1") as c:
        yield c
    services.store.close()


async def test_a_body_over_the_limit_is_413_announced_or_streamed(
        client: httpx.AsyncClient) -> None:
    big = b'{"section": 1, "label": "' + b"x" * (2 * LIMIT) + b'"}'
    for path in ("/api/trials", "/api/campaigns", "/api/rig/move"):
        answer = await client.post(path, content=big, headers=AUTH)
        assert answer.status_code == 413, (path, answer.text)
        assert "limit" in answer.json()["detail"]

    async def chunks() -> AsyncIterator[bytes]:  # no Content-Length: the limit counts what arrives
        yield b'{"section": 1, "label": "'
        for _ in range(4):
            yield b"y" * LIMIT
        yield b'"}'

    streamed = await client.post("/api/trials", content=chunks(), headers=AUTH)
    assert streamed.status_code == 413, streamed.text
    assert (await client.get("/api/trials")).json() == []  # nothing was created


@pytest.mark.parametrize(("path", "text", "field"), [
    ("/api/trials", '{"section": 1, "settle_s": NaN}', "settle_s"),
    ("/api/trials", '{"section": 1, "settle_s": Infinity}', "settle_s"),
    ("/api/trials", '{"section": NaN}', "section"),
    ("/api/trials", '{"section": 1e999}', "section"),
    ("/api/campaigns", '{"settle_s": -Infinity}', "settle_s"),
    ("/api/rig/move", '{"actuator": "A", "target": NaN}', "target"),
    ("/api/rig/move", '{"actuator": "A", "target": 10, "timeout_s": NaN}', "timeout_s"),
    ("/api/rig/move", '{"actuator": "A", "target": 10, "timeout_s": Infinity}', "timeout_s"),
    ("/api/rig/rate", '{"hz": Infinity}', "hz"),
    ("/api/rig/slide", '{"side": "B", "target": NaN}', "target"),
])
async def test_nan_and_infinity_are_422_naming_the_field(
        client: httpx.AsyncClient, path: str, text: str, field: str) -> None:
    answer = await client.post(path, content=text, headers=AUTH)
    assert answer.status_code == 422, (path, text, answer.text)
    assert field in answer.text


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/api/trials", {"section": -1}, "section"),
    ("/api/trials", {"section": 1, "max_steps": -10}, "max_steps"),
    ("/api/trials", {"section": 1, "max_steps": 10**20}, "max_steps"),
    ("/api/trials", {"section": 1, "samples_per_step": 2**63}, "samples_per_step"),
    ("/api/trials", {"section": 1, "settle_s": -0.5}, "settle_s"),
    ("/api/campaigns", {"repeats": 10**9}, "repeats"),
    ("/api/campaigns", {"sections": [1, -2]}, "sections"),
    ("/api/rig/move", {"actuator": "A", "target": 2**63}, "target"),
    ("/api/rig/move", {"actuator": "B", "target": -(2**63)}, "target"),
    ("/api/rig/move", {"actuator": "A", "target": 10, "timeout_s": -1}, "timeout_s"),
    ("/api/rig/rate", {"hz": -5}, "hz"),
    ("/api/rig/rate", {"hz": 0}, "hz"),
    ("/api/rig/slide", {"side": "L", "target": 2**40}, "target"),
])
async def test_negative_and_huge_numbers_are_422_naming_the_field(
        client: httpx.AsyncClient, path: str, body: dict[str, Any], field: str) -> None:
    answer = await client.post(path, json=body, headers=AUTH)
    assert answer.status_code == 422, (path, body, answer.text)
    assert field in answer.text


@pytest.mark.parametrize(("path", "body"), [
    ("/api/trials", {"section": 1, "sneaky": True}),
    ("/api/campaigns", {"sections": [1], "priority": 9}),
    ("/api/campaigns", {"trials": [{"section": 1, "speed": 2}]}),
    ("/api/rig/move", {"actuator": "A", "target": 10, "force": 1}),
    ("/api/rig/rate", {"hz": 20, "burst": 1}),
    ("/api/rig/slide", {"side": "L", "target": 10, "fast": True}),
])
async def test_unknown_fields_are_refused_by_name(
        client: httpx.AsyncClient, path: str, body: dict[str, Any]) -> None:
    answer = await client.post(path, json=body, headers=AUTH)
    assert answer.status_code == 422, (path, body, answer.text)
    unknown = [k for k in body if k not in ("section", "sections", "actuator", "target", "hz",
                                            "side", "trials")]
    name = unknown[0] if unknown else "speed"
    assert name in answer.text and "extra" in answer.text.lower()


async def test_bad_ids_and_queries_are_4xx(client: httpx.AsyncClient) -> None:
    for path in ("/api/trials/-1", "/api/trials/0", "/api/trials/1e3",
                 f"/api/trials/{2**70}", "/api/campaigns/-4",
                 "/api/trials/1/rows?offset=-1", "/api/trials/1/rows?limit=0",
                 f"/api/trials/1/rows?limit={10**9}", "/api/trials/1/csv?layout=../../x"):
        answer = await client.get(path)
        assert answer.status_code in (404, 422), (path, answer.status_code, answer.text)
