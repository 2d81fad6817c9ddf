"""Health, status and metrics."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from cdmsense.api.deps import ServicesDep


def router() -> APIRouter:
    api = APIRouter(tags=["system"])

    @api.get("/api/health")
    async def health(services: ServicesDep) -> dict[str, Any]:
        """Liveness: answers whenever the daemon runs; needs no token."""
        return {"status": "ok", "version": services.version,
                "rig_connected": services.rig.connected}

    @api.get("/api/status")
    async def status(services: ServicesDep) -> dict[str, Any]:
        """Rig link (connection, HELLO, counters, latest sample), camera, model, running trial."""
        return services.status()

    @api.get("/metrics", response_class=Response)
    async def metrics(request: Request) -> Response:
        """Prometheus text exposition."""
        return Response(generate_latest(request.app.state.registry),
                        media_type=CONTENT_TYPE_LATEST)

    return api
