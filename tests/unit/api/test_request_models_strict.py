"""Every request model the app takes is strict about JSON types (issue 12, item 9).

A sweep over the app's own routes, so a field added later (a depth, a seed, a replay control)
is covered without anyone remembering to list it: every ``int``, ``float`` or ``bool`` in a
request body must be a :mod:`cdmsense.jsontypes` type (or its model strict), never pydantic's
lax one, which reads ``"20"`` as 20 and ``true`` as 1. ``tests/faults/test_bad_input.py`` sends
such bodies over HTTP.
"""

from __future__ import annotations

import inspect
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel, SecretStr

from cdmsense.api.app import create_app
from cdmsense.compose import build_services
from cdmsense.config import Settings

SCALARS = (int, float, bool)


def _guarded(metadata: list[Any]) -> bool:
    # JsonInt/JsonFloat refuse strings and booleans in a BeforeValidator; JsonBool is Strict.
    return any(type(m).__name__ in ("Strict", "BeforeValidator") for m in metadata)


def _lax_scalars(annotation: Any, metadata: list[Any]) -> Iterator[Any]:
    if typing.get_origin(annotation) is typing.Annotated:
        base, *more = typing.get_args(annotation)
        yield from _lax_scalars(base, [*metadata, *more])
    elif annotation in SCALARS:
        if not _guarded(metadata):
            yield annotation
    else:
        for arg in typing.get_args(annotation):
            yield from _lax_scalars(arg, [])


def _models(annotation: Any) -> list[type[BaseModel]]:
    found = [annotation] if inspect.isclass(annotation) and issubclass(annotation,
                                                                        BaseModel) else []
    for arg in typing.get_args(annotation):
        found += _models(arg)
    return found


def _routes(routes: list[Any]) -> Iterator[Any]:
    for route in routes:
        included = getattr(route, "original_router", None)  # FastAPI's included routers
        if included is not None:
            yield from _routes(included.routes)
        else:
            yield route


def request_models(tmp_path: Path) -> dict[type[BaseModel], str]:
    settings = Settings(data_dir=tmp_path, token=SecretStr("strict-models-token-0123456"),
                        rig="/nonexistent/tty", camera="none", web_dir=tmp_path / "web")
    services = build_services(settings)
    try:
        app = create_app(settings, services)
        found: dict[type[BaseModel], str] = {}

        def walk(model: type[BaseModel], where: str) -> None:
            if model in found:
                return
            found[model] = where
            for field in model.model_fields.values():
                for inner in _models(field.annotation):
                    walk(inner, where)

        for route in _routes(list(app.router.routes)):
            dependant = getattr(route, "dependant", None)
            for param in [] if dependant is None else dependant.body_params:
                for model in _models(param.field_info.annotation):
                    walk(model, f"{sorted(route.methods)} {route.path}")
        return found
    finally:
        services.store.close()


def test_no_request_model_reads_strings_or_booleans_as_numbers(tmp_path: Path) -> None:
    models = request_models(tmp_path)
    names = {m.__name__ for m in models}
    # The sweep sees the bodies it must (a sweep that found nothing would pass vacuously).
    assert {"TrialSpec", "CampaignSpec", "MoveRequest", "SlideRequest", "HomeRequest",
            "ScanStart", "ReplayControl"} <= names, names
    lax = [f"{where}: {model.__name__}.{name} ({field.annotation})"
           for model, where in models.items()
           for name, field in model.model_fields.items()
           if not model.model_config.get("strict")
           and any(True for _ in _lax_scalars(field.annotation, list(field.metadata)))]
    assert lax == [], "lax JSON types (use cdmsense.jsontypes):\n" + "\n".join(lax)
