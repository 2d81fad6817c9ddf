"""No coercion in any request model: every number and boolean field of every JSON body.

The fields come from the daemon's own OpenAPI schema (request bodies, their ``$ref``\\ s and
nested models), so a field added later is covered without anyone listing it (the hand-made
list in ``tests/faults/test_bad_input.py`` names the fields known when it was written). Each
is sent as a string (``"1"``, ``"true"``), a number field also as a boolean, and must be a 422
whose errors name that field with a type error, nothing created.
"""

from __future__ import annotations

import re
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from support.app_client import app_client

TOKEN = "coercion-sweep-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ESTOP = "/api/rig/stop"  # its body is a note the e-stop ignores when it is not one
SCALARS = {"integer", "number", "boolean"}


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", web_dir=tmp_path / "web")
    async with app_client(settings) as c:
        yield c


def _resolve(schema: dict[str, Any], spec: dict[str, Any]) -> dict[str, Any]:
    ref = schema.get("$ref")
    if ref is None:
        return schema
    target: Any = spec
    for part in ref.removeprefix("#/").split("/"):
        target = target[part]
    return _resolve(target, spec)


def _kinds(schema: dict[str, Any], spec: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The alternatives a field may be (``anyOf``/``oneOf`` opened, refs resolved)."""
    schema = _resolve(schema, spec)
    alternatives = schema.get("anyOf") or schema.get("oneOf")
    if alternatives:
        for alternative in alternatives:
            yield from _kinds(alternative, spec)
    else:
        yield schema


def _wrong_values(field: dict[str, Any], spec: dict[str, Any]) -> list[Any]:
    """Values of the wrong JSON type a coercing parser would accept for ``field``."""
    kinds = list(_kinds(field, spec))
    types = {k.get("type") for k in kinds}
    if types & {"string", None} and not types & SCALARS:
        return []  # a text field (or one with no type): strings are right
    wrong: list[Any] = []
    if types & {"integer", "number"} and "string" not in types:
        wrong += ["1", True]
    if "boolean" in types and "string" not in types:
        wrong += ["true", 1]
    for kind in kinds:
        if kind.get("type") == "array":
            items = list(_kinds(kind.get("items", {}), spec))
            if {i.get("type") for i in items} & {"integer", "number"} and not any(
                    i.get("type") == "string" for i in items):
                wrong.append(["1"])
    return wrong


def _bodies(spec: dict[str, Any]) -> Iterator[tuple[str, str, str, dict[str, Any]]]:
    """(method, path, field, a body with the field wrong) for every scalar field of every JSON
    request body, one level into nested models (a campaign's ``trials``)."""
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            if method not in ("post", "put", "patch", "delete") or path == ESTOP:
                continue
            content = operation.get("requestBody", {}).get("content", {})
            if "application/json" not in content:
                continue
            concrete = re.sub(r"\{[^}]+\}", "1", path)
            for model in _kinds(content["application/json"]["schema"], spec):
                for name, field in model.get("properties", {}).items():
                    for value in _wrong_values(field, spec):
                        yield method.upper(), concrete, name, {name: value}
                    for inner in _nested_models(field, spec):
                        for sub, sub_field in inner.get("properties", {}).items():
                            for value in _wrong_values(sub_field, spec):
                                yield method.upper(), concrete, sub, {name: [{sub: value}]}


def _nested_models(field: dict[str, Any], spec: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The models in an array field's items (a campaign's explicit ``trials``)."""
    for kind in _kinds(field, spec):
        if kind.get("type") == "array":
            for item in _kinds(kind.get("items", {}), spec):
                if item.get("properties"):
                    yield item


async def test_no_number_or_boolean_field_of_any_request_model_is_coerced(
        client: httpx.AsyncClient) -> None:
    spec = (await client.get("/openapi.json")).json()
    cases = list(_bodies(spec))
    fields = {(path, name) for _, path, name, _ in cases}
    assert any(isinstance(body.get("trials"), list) for _, _, _, body in cases)  # nested
    # The sweep reaches the newest models too.
    assert {("/api/campaigns", "repeats"), ("/api/scan/start", "sweeps"),
            ("/api/rig/slide", "wait"), ("/api/trials", "depth_mm")} <= fields, sorted(fields)
    coerced = []
    for method, path, name, body in cases:
        answer = await client.request(method, path, json=body, headers=AUTH)
        errors = answer.json().get("detail") if answer.status_code == 422 else None
        named = isinstance(errors, list) and any(
            name in [str(part) for part in error.get("loc", [])]
            and error.get("type") != "missing" for error in errors)
        if not named:
            coerced.append((method, path, body, answer.status_code, answer.text[:160]))
    assert not coerced, coerced
    assert (await client.get("/api/trials")).json() == []
    assert (await client.get("/api/campaigns")).json() == []
