"""The model registry: list the models, switch the active one (DESIGN §8)."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.estimator import Estimator, ModelError, UnknownModel


class ModelList(BaseModel):
    active: str | None = Field(description="name of the model the estimator runs")
    estimator: dict[str, Any] = Field(description="latency (µs), budget and warnings")
    models: list[dict[str, Any]] = Field(
        description="every model found: sidecar summary, test metrics (mm), latency so far; "
                    "broken ones with ok=false and the error")


class Activated(BaseModel):
    active: str
    model: dict[str, Any]


def _estimator(services: Any) -> Estimator:
    est = getattr(services, "estimator", None)
    if not isinstance(est, Estimator):
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE,
                            "the estimator is not running in this daemon")
    return est


def router() -> APIRouter:
    api = APIRouter(prefix="/api/models", tags=["models"])

    @api.get("", response_model=ModelList)
    async def list_models(services: ServicesDep) -> ModelList:
        """The registry: shipped models and those in the data directory, with their metrics."""
        est = _estimator(services)
        models = await asyncio.to_thread(est.models)
        return ModelList(active=est.active_name, estimator=est.status(), models=models)

    @api.post("/{name}/activate", response_model=Activated, dependencies=[TokenDep],
              responses={401: {"description": "no access token"},
                         403: {"description": "wrong access token"},
                         404: {"description": "no model of that name"},
                         409: {"description": "the model is broken or does not match its "
                                              "sidecar; the previous model stays active"}})
    async def activate(name: str, services: ServicesDep) -> Activated:
        """Make a model the active one; the stream switches between two estimates."""
        est = _estimator(services)
        try:
            # Building the session reads the file: off the loop. The swap itself is atomic.
            entry = await asyncio.to_thread(est.activate, name)
        except UnknownModel as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
        except ModelError as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        return Activated(active=entry.name, model=entry.summary())

    return api
