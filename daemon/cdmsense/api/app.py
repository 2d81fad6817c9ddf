"""The FastAPI application, built by a factory from settings (no module-level app)."""

from __future__ import annotations

import errno
import json
import logging
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import FastAPI, Query, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.trustedhost import TrustedHostMiddleware

from cdmsense import __version__
from cdmsense.api import (
    calibration,
    camera,
    campaigns,
    events,
    history,
    models,
    recordings,
    rig,
    scan,
    shape,
    signals,
    system,
    trials,
)
from cdmsense.api.auth import COOKIE_NAME, allowed_hosts, load_or_create_token, token_matches
from cdmsense.api.docs import PAGE_PATHS, install_docs
from cdmsense.api.guards import BodyGuard, OriginGuard, RemoteTokenGuard
from cdmsense.api.headers import SecurityHeaders
from cdmsense.api.metrics import build_registry
from cdmsense.api.shape_clients import ShapeHub
from cdmsense.api.shape_socket import ShapeSocketServer
from cdmsense.api.state import STATE_KEY, ApiState, EventClients, api_state
from cdmsense.config import Settings
from cdmsense.service import ClientCounts, Services, shutdown, supervise
from cdmsense.store.errors import StoreBusy, StoreError, StoreFull
from cdmsense.trials.archive import CampaignArchives

log = logging.getLogger(__name__)

DESCRIPTION = """
Acquisition daemon and dashboard for data-driven shape sensing of a cable-driven continuum
manipulator with two sliding resistive flex sensors. State-changing requests need the access
token (`Authorization: Bearer <token>`); units are in the field names and descriptions.
"""

# Request bodies, by route (DESIGN §7): every JSON request of this API is a few hundred bytes;
# a campaign with 200 explicit trials about 80 kB. Only the calibration upload carries files,
# up to ``max_body_bytes`` in all (each image also has its own byte and pixel budget).
JSON_BODY_BYTES = 64 * 1024
ROUTE_BODY_BYTES = {"/api/campaigns": 256 * 1024}
UPLOAD_ROUTES = frozenset({"/api/calibration/camera", "/api/calibration/camera/upload"})
MAX_ERRORS_SHOWN = 32


class SafeJSONResponse(JSONResponse):
    """JSON that can always be written: non-ASCII escaped, so a lone surrogate echoed from the
    request (``"\\ud800"``) is an escape sequence, never an encoding error (a 500)."""

    def render(self, content: Any) -> bytes:
        return json.dumps(content, ensure_ascii=True, allow_nan=False,
                          separators=(",", ":")).encode("ascii")


def create_app(settings: Settings, services: Services) -> FastAPI:
    """Build the app around ``services``; its lifespan starts and stops every task of them,
    and the daemon's own ``/ws/shape`` server (:func:`shape_sockets` gives it to uvicorn)."""
    token = load_or_create_token(settings)
    sockets = ShapeSocketServer(settings, token, services.shape.add_sink)
    event_clients = EventClients()
    shape_hub = ShapeHub(services.shape, sockets)

    def clients() -> ClientCounts:
        return ClientCounts(events=event_clients.count, shape=shape_hub.client_count)

    state = ApiState(services=services, token=token, shape=shape_hub,
                     archives=CampaignArchives(services.store, settings.data_dir / "archives"),
                     registry=build_registry(services, clients), events=event_clients,
                     clients=clients)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        supervisor = await supervise(services)
        sockets.start()
        try:
            yield
        finally:
            sockets.stop()
            await shutdown(supervisor)

    # The documentation pages are the package's own (served offline), not FastAPI's CDN ones.
    app = FastAPI(title="CDMSense", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan, docs_url=None, redoc_url=None,
                  swagger_ui_oauth2_redirect_url=None)
    install_docs(app)
    setattr(app.state, STATE_KEY, state)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, and a NaN or an infinity in it cannot be
        # written as JSON: the answer was a 500. Non-finite numbers are echoed as text; the
        # list is cut short so that a body full of mistakes gets a short answer.
        errors = list(exc.errors())
        shown = _json_safe(jsonable_encoder(_json_safe(errors[:MAX_ERRORS_SHOWN])))
        if len(errors) > MAX_ERRORS_SHOWN:
            shown.append({"type": "too_many_errors", "loc": ["body"], "input": None,
                          "msg": f"and {len(errors) - MAX_ERRORS_SHOWN} more errors"})
        return SafeJSONResponse({"detail": shown}, status_code=422)

    @app.exception_handler(StoreBusy)
    async def store_busy(request: Request, exc: StoreBusy) -> JSONResponse:
        # The read pool's bound (store/read_pool.py): a burst of reads waits no longer than
        # the ones ahead of it; one beyond the bound is told to come back.
        return SafeJSONResponse({"detail": str(exc)}, status_code=503,
                                headers={"Retry-After": "1"})

    @app.exception_handler(StoreError)
    async def store_refused(request: Request, exc: StoreError) -> JSONResponse:
        # The store refused a write (a full disk, an I/O error): the daemon's state, not the
        # request's fault, so not a 4xx; and a named cause, not a bare 500. The daemon goes on
        # (reads still work; a full disk's reserve is given up, docs/reliability.md).
        full = isinstance(exc, StoreFull)
        log.error("%s %s: the store refused the write: %s", request.method, request.url.path,
                  exc)
        cause = "the database or disk is full" if full else str(exc)
        return SafeJSONResponse(
            {"detail": f"the store could not write this ({cause}); try again when the data "
                       f"directory ({settings.data_dir}) has room"},
            status_code=507 if full else 503)

    @app.exception_handler(OSError)
    async def file_refused(request: Request, exc: OSError) -> JSONResponse:
        # A file the daemon writes beside the store (a model's files, a campaign's archive)
        # met a full disk or an I/O error: as the store's refusal, the cause named, not a 500
        # (which also dropped the client's connection). The write's own cleanup has run.
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        log.error("%s %s: a file could not be written or read: %s", request.method,
                  request.url.path, exc)
        if full:
            detail = (f"the daemon could not write this (the disk is full); try again when the "
                      f"data directory ({settings.data_dir}) has room")
        else:
            detail = (f"the daemon could not read or write a file for this "
                      f"({exc.strerror or type(exc).__name__}); see its log")
        return SafeJSONResponse({"detail": detail}, status_code=507 if full else 503)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code in (204, 304):
            return Response(status_code=exc.status_code, headers=exc.headers)
        return SafeJSONResponse({"detail": _json_safe(exc.detail)}, status_code=exc.status_code,
                                headers=exc.headers)

    for module in (system, rig, events, trials, campaigns, camera, calibration, models, shape,
                   recordings, signals, history, scan):
        app.include_router(module.router())

    @app.get("/", include_in_schema=False, response_model=None)
    async def dashboard(token_q: Annotated[str | None, Query(alias="token")] = None) -> Response:
        if token_q is not None:
            if not token_matches(token_q, token):
                return JSONResponse({"detail": "wrong access token in the URL"}, status_code=403)
            response = RedirectResponse("/", status_code=303)
            response.set_cookie(COOKIE_NAME, token, httponly=True, samesite="strict",
                                secure=False, path="/")
            return response
        index = settings.web_dir / "index.html"
        if not index.is_file():
            return JSONResponse({"detail": f"dashboard files not found in {settings.web_dir}"},
                                status_code=404)
        return FileResponse(index)

    if settings.web_dir.is_dir():
        app.mount("/static", StaticFiles(directory=settings.web_dir), name="static")

    def body_limit(path: str, kind: str) -> int:
        if kind == "multipart/form-data" and path == "/api/models":
            return settings.max_model_upload_bytes  # an ONNX file, its sidecar and figures
        if kind == "multipart/form-data" and path in UPLOAD_ROUTES:
            return settings.max_body_bytes
        return min(ROUTE_BODY_BYTES.get(path, JSON_BODY_BYTES), settings.max_body_bytes)

    # Added innermost first: a request meets the security headers' wrapper, then the Host
    # check, then the Origin check, the remote token, and the body limits, in that order.
    app.add_middleware(BodyGuard, limit=body_limit)
    if not settings.loopback_only:
        app.add_middleware(RemoteTokenGuard, token=token)
    app.add_middleware(OriginGuard, settings=settings)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts(settings))
    app.add_middleware(SecurityHeaders, docs_paths=PAGE_PATHS)
    return app


def shape_sockets(app: FastAPI) -> ShapeSocketServer:
    """The app's own ``/ws/shape`` server, whose ``claim`` the server's connection protocol
    (:func:`cdmsense.api.http_protocol.server_protocol`) takes as its ``takeover``."""
    return api_state(app).shape.sockets


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, bytes):  # an echoed body that was not JSON
        return value.decode("utf-8", "backslashreplace")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value
