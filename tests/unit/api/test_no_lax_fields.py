"""No request field of the API coerces (README: "no coercion (``"20"`` is not a number)"): every
number or boolean of every JSON body the routes take refuses ``"1"`` and ``"true"``."""

from __future__ import annotations

import typing
from pathlib import Path

from pydantic import BaseModel, ValidationError

from cdmsense.api.app import create_app
from cdmsense.compose import Choices, build_services
from cdmsense.config import Settings
from support.twin import twin_rig


def _accepts(model: type[BaseModel], key: str, value: object) -> bool:
    """Whether ``model`` takes ``value`` for the field ``key`` (other fields' errors aside)."""
    try:
        model.model_validate({key: value})
    except ValidationError as exc:
        return not any(tuple(e["loc"][:1]) == (key,) for e in exc.errors())
    return True


def _models(annotation: object) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in _models(arg)]


def _subclasses(cls: type[BaseModel]) -> list[type[BaseModel]]:
    return [cls, *(s for sub in cls.__subclasses__() for s in _subclasses(sub))]


def _body_models(tmp_path: Path) -> set[type[BaseModel]]:
    """The models of every JSON request body in the daemon's OpenAPI document."""
    settings = Settings(data_dir=tmp_path, rig="sim", camera="none", web_dir=tmp_path / "web")
    services = build_services(settings, choices=Choices(rig=twin_rig().parts))
    try:
        doc = create_app(settings, services).openapi()
    finally:
        services.close()
    names = set()
    for ops in doc["paths"].values():
        for op in ops.values():
            schema = op.get("requestBody", {}).get("content", {}).get(
                "application/json", {}).get("schema", {})
            for ref in [schema.get("$ref"), *(s.get("$ref") for s in schema.get("anyOf", []))]:
                if ref:
                    names.add(ref.rsplit("/", 1)[1])
    by_name = {m.__name__: m for m in _subclasses(BaseModel) if m.__module__.startswith(
        "cdmsense.")}
    assert names <= by_name.keys(), f"body schemas not found as models: {names - by_name.keys()}"
    return {by_name[n] for n in names}


def test_no_body_field_reads_a_string_as_a_number_or_a_boolean(tmp_path: Path) -> None:
    todo = list(_body_models(tmp_path))
    assert todo, "no JSON bodies found?"
    seen: set[type[BaseModel]] = set()
    lax = []
    while todo:
        model = todo.pop()
        if model in seen:
            continue
        seen.add(model)
        for name, info in model.model_fields.items():
            todo += _models(info.annotation)
            key = info.alias or name
            if _accepts(model, key, "abc"):
                continue  # a text field
            for text in ("1", "true", "0.5"):
                if _accepts(model, key, text):
                    lax.append(f"{model.__name__}.{name} accepts {text!r}")
                    break
    assert not lax, "request fields that coerce strings:\n" + "\n".join(lax)


def test_a_campaign_s_depths_are_numbers_not_strings() -> None:
    from cdmsense.trials.spec import CampaignSpec

    errors = []
    try:
        CampaignSpec.model_validate({"depths": ["40", 50.0]})
    except ValidationError as exc:
        errors = [tuple(e["loc"]) for e in exc.errors()]
    assert ("depths", "list[constrained-float]", 0) in errors or any(
        loc[:1] == ("depths",) and 0 in loc for loc in errors), errors
