"""The daemon's app in-process, without its lifespan: the HTTP layer alone (no rig, no tasks),
for tests of what a request gets back."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import httpx

from cdmsense.api.app import create_app
from cdmsense.compose import build_services
from cdmsense.config import Settings


@asynccontextmanager
async def app_client(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    """An httpx client on the app built from ``settings``; its store is closed afterwards."""
    services = build_services(settings)
    app = create_app(settings, services)
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://127.0.0.1") as client:
            yield client
    finally:
        services.store.close()
