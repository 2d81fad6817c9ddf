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
import pytest_asyncio
from pydantic import SecretStr

from cdmsense.api.app import create_app
from cdmsense.compose import build_services
from cdmsense.config import Settings
from support.app_client import app_client

TOKEN = "bad-input-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
LIMIT = 4096


# One app for the module (building its services takes about a second): every request here is
# refused, so none changes what the next test sees, and the checks that nothing was created
# (``GET /api/trials`` is empty) hold for the module as a whole.
pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def client(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[httpx.AsyncClient]:
    data = tmp_path_factory.mktemp("bad-input")
    settings = Settings(data_dir=data, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", max_body_bytes=LIMIT, web_dir=data / "web")
    async with app_client(settings) as c:
        yield c


async def trials(client: httpx.AsyncClient) -> list[dict[str, Any]]:
    """Every trial the app has (a refused request must not add one)."""
    answer = await client.get("/api/trials")
    assert answer.status_code == 200, answer.text
    return answer.json()  # type: ignore[no-any-return]


async def test_a_body_over_the_limit_is_413_announced_or_streamed(
        client: httpx.AsyncClient) -> None:
    before = await trials(client)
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
    assert await trials(client) == before  # nothing was created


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


# --------------------------------------------------------------------- strict JSON types


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/api/trials", {"section": 1, "max_steps": "20", "increment": 10}, "max_steps"),
    ("/api/trials", {"section": 1, "samples_per_step": True}, "samples_per_step"),
    ("/api/trials", {"section": "1"}, "section"),
    ("/api/trials", {"section": True}, "section"),
    ("/api/trials", {"section": 1, "settle_s": "0.5"}, "settle_s"),
    ("/api/trials", {"section": 1, "frames_per_step": False}, "frames_per_step"),
    ("/api/campaigns", {"repeats": "2"}, "repeats"),
    ("/api/campaigns", {"sections": ["1", 2]}, "sections"),
    ("/api/campaigns", {"trials": [{"section": 1, "increment": "10"}]}, "increment"),
    ("/api/rig/move", {"actuator": "A", "target": "10"}, "target"),
    ("/api/rig/move", {"actuator": "A", "target": 10, "wait": "yes"}, "wait"),
    ("/api/rig/move", {"actuator": "A", "target": 10, "wait": 1}, "wait"),
    ("/api/rig/move", {"actuator": "A", "target": 10, "timeout_s": "5"}, "timeout_s"),
    ("/api/rig/rate", {"hz": True}, "hz"),
    ("/api/rig/slide", {"side": "L", "target": 10, "wait": "true"}, "wait"),
    # Fields added since (depths, patterns, scan, SLIDE's and HOME's waits, replay control).
    ("/api/rig/slide", {"side": "L", "target": 10, "timeout_s": "5"}, "timeout_s"),
    ("/api/rig/home", {"side": "B", "timeout_s": True}, "timeout_s"),
    ("/api/scan/start", {"sweeps": "2"}, "sweeps"),
    ("/api/trials", {"section": 1, "pattern_seed": "3"}, "pattern_seed"),
    ("/api/trials", {"section": 1, "pattern_seed": True}, "pattern_seed"),
    ("/api/trials", {"section": 1, "depth_offset_mm": "0.5"}, "depth_offset_mm"),
    ("/api/trials", {"depth_mm": "30"}, "depth_mm"),
    ("/api/campaigns", {"depth_jitter_mm": True}, "depth_jitter_mm"),
    ("/api/campaigns", {"pattern_seed": "1"}, "pattern_seed"),
    ("/api/campaigns", {"depths": ["30", 40]}, "depths"),
    ("/api/replay", {"paused": "yes"}, "paused"),
    ("/api/replay", {"speed": "2"}, "speed"),
])
async def test_strings_and_booleans_are_never_read_as_numbers(
        client: httpx.AsyncClient, path: str, body: dict[str, Any], field: str) -> None:
    before = await trials(client)
    answer = await client.post(path, json=body, headers=AUTH)
    assert answer.status_code == 422, (path, body, answer.text)
    assert field in answer.text
    assert await trials(client) == before


# --------------------------------------------------------------------- text that is not text


@pytest.mark.parametrize(("path", "text"), [
    ("/api/trials", '{"section": 1, "label": "\\ud800"}'),
    ("/api/trials", '{"section": "\\ud800"}'),
    ("/api/trials", '{"section": 1, "\\udfff": 1}'),
    ("/api/campaigns", '{"label": "ok \\udc00 no"}'),
    ("/api/campaigns", '{"trials": [{"section": 1, "label": "\\ud83d"}]}'),
    ("/api/rig/move", '{"actuator": "\\ud800", "target": 10}'),
    ("/api/calibration/camera", '{"square_mm": 5, "pattern": "\\ud800"}'),
    ("/api/calibration/camera/capture", '{"square_mm": 5, "pattern": "\\ud800"}'),
])
async def test_a_lone_surrogate_is_422_never_500(
        client: httpx.AsyncClient, path: str, text: str) -> None:
    before = await trials(client)
    answer = await client.post(path, content=text, headers=AUTH)
    assert answer.status_code == 422, (path, text, answer.status_code, answer.text)
    assert answer.json()["detail"]
    assert await trials(client) == before
    # A surrogate pair spelled as escapes is one real character, and fine.
    good = await client.post("/api/trials", content='{"section": 1, "label": "\\ud83d\\ude00"}',
                             headers=AUTH)
    assert good.status_code == 201 and good.json()["label"] == "\N{GRINNING FACE}"


# --------------------------------------------------------------------- bounded bodies


async def test_wide_deep_or_long_bodies_within_the_size_limit_are_422_naming_the_bound(
        tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", web_dir=tmp_path / "web")  # the default limits
    services = build_services(settings)
    app = create_app(settings, services)
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://127.0.0.1") as c:
            wide = "{" + ",".join(f'"k{i}":0' for i in range(5000)) + "}"  # ~40 kB
            long = "[" + ",".join("0" for _ in range(30000)) + "]"  # ~60 kB
            deep = "[" * 20000 + "]" * 20000
            nested = '{"trials": [' + "[" * 12 + "1" + "]" * 12 + "]}"
            for path, text, words in (
                    ("/api/trials", wide, "fields in one object"),
                    ("/api/campaigns", long, "items in one array"),
                    ("/api/campaigns", deep, "deeper"),
                    ("/api/campaigns", nested, "deeper"),
                    ("/api/rig/move", wide, "fields in one object")):
                answer = await c.post(path, content=text, headers=AUTH)
                assert answer.status_code == 422, (path, answer.status_code, answer.text[:300])
                assert words in answer.text, answer.text[:300]
                assert len(answer.content) < 2000  # a short answer, not an echo of the body
            # The 2.6 MB body of 200 000 keys and the 8-million-element array: over the
            # route's limit by far, refused by size before anything parses them.
            for text in ("{" + ",".join(f'"k{i}":0' for i in range(200_000)) + "}",
                         "[" + "0," * 8_000_000 + "0]"):
                answer = await c.post("/api/trials", content=text, headers=AUTH)
                assert answer.status_code == 413, answer.text
                assert "limit of 65536 bytes" in answer.json()["detail"]
            assert (await c.get("/api/trials")).json() == []
            # A full campaign of 200 explicit trials is well inside the bounds.
            many = {"trials": [{"section": 1 + i % 5, "label": "x" * 200, "direction": "both",
                                "max_steps": 1440, "increment": 10, "settle_s": 0.5,
                                "samples_per_step": 10, "frames_per_step": 5}
                               for i in range(200)]}
            answer = await c.post("/api/campaigns", json=many, headers=AUTH)
            assert answer.status_code == 201, answer.text[:500]
    finally:
        services.store.close()


async def test_a_body_full_of_mistakes_gets_a_short_answer(client: httpx.AsyncClient) -> None:
    body = {"section": 1, **{f"unknown{i}": i for i in range(60)}}
    answer = await client.post("/api/trials", json=body, headers=AUTH)
    assert answer.status_code == 422
    detail = answer.json()["detail"]
    assert len(detail) <= 33 and detail[-1]["msg"].startswith("and ")
