"""The hub's web page and its small API (FastAPI, as the daemon's), built by a factory.

Access is the daemon's (DESIGN §7): loopback by default; every state-changing request needs the
hub's token but STOP, which anyone the hub lets in may press; ``Host`` and ``Origin`` are
checked; bodies are bounded. What a command may do on a rig is then decided again by the NATS
server, by the hub's own NATS user (docs/fleet.md).

| route | token | does |
|---|---|---|
| ``GET /api/rigs`` | — | every rig: presence, state, e-stop, trial and campaign progress |
| ``POST /api/rigs/{rig}/campaigns`` | yes | start a campaign (a CampaignSpec body, or none) |
| ``POST /api/rigs/{rig}/stop`` | no | the e-stop of that rig |
| ``POST /api/rigs/{rig}/cmd/{verb}`` | yes | any other command (reset, pause, ...) |
| ``GET /api/archives`` · ``GET /api/archives/{name}`` | — | list, download |
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import tempfile
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any

from fastapi import Body, Depends, FastAPI, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.background import BackgroundTask
from starlette.middleware.trustedhost import TrustedHostMiddleware

from cdmsense import __version__
from cdmsense.api.auth import (
    HEADER_NAME,
    allowed_hosts,
    bearer,
    load_or_create_token,
    token_matches,
)
from cdmsense.api.docs import PAGE_PATHS, install_docs
from cdmsense.api.guards import BodyGuard, OriginGuard
from cdmsense.api.headers import SecurityHeaders
from cdmsense.config import Settings
from cdmsense.fleet.wire import COMMANDS, RIG_ID_RE, Reply
from cdmsense.hub.lab import Lab

BODY_BYTES = 256 * 1024
# Not the daemon's cookie name: cookies do not separate the ports of one host, and a hub beside
# a daemon on one machine must not overwrite the daemon's token in the browser (or the other way).
COOKIE_NAME = "cdmsense_hub_token"
OPEN_PATHS = ("/api/health",)
SHUTDOWN_TIMEOUT_S = 5.0


def _reply_response(reply: Reply) -> JSONResponse:
    code = int(reply.get("status", 502))
    if code >= 400:
        return JSONResponse({"detail": reply.get("detail")}, status_code=code)
    return JSONResponse(reply.get("body"), status_code=code)


def _stop_via(raw: bytes) -> tuple[str, str]:
    """``(via, note)`` from the hub's e-stop body, which is never a reason to refuse it."""
    if not raw.strip():
        return "hub", ""
    try:
        body = json.loads(raw)
    except ValueError:  # not JSON, not UTF-8
        body = None
    if isinstance(body, dict) and set(body) <= {"via"} and isinstance(body.get("via", ""), str):
        return str(body.get("via", "hub"))[:64] or "hub", ""
    if body is None and raw.strip() == b"null":
        return "hub", ""
    return "hub", " (its body was ignored: expected nothing or {\"via\": ...})"


def _is_estop(path: str) -> bool:
    """``/api/rigs/{rig}/stop``: its body is handed over bounded, never refused."""
    parts = path.split("/")
    return len(parts) == 5 and parts[:3] == ["", "api", "rigs"] and parts[4] == "stop"


def _temporary_file() -> Path:
    fd, tmp = tempfile.mkstemp(prefix="cdmsense-hub-", suffix=".zip")
    os.close(fd)
    return Path(tmp)


def create_hub_app(settings: Settings, lab: Lab, web_dir: Path) -> FastAPI:
    """The hub's app around ``lab``; its lifespan runs the lab's NATS side."""
    token = load_or_create_token(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        task = asyncio.create_task(lab.run(), name="hub-lab")
        try:
            yield
        finally:
            task.cancel("hub stopping")
            with contextlib.suppress(asyncio.CancelledError, TimeoutError):
                await asyncio.wait_for(task, SHUTDOWN_TIMEOUT_S)

    app = FastAPI(title="CDMSense hub", version=__version__, lifespan=lifespan,
                  description="One page for the lab's rigs, over NATS JetStream.",
                  docs_url=None, redoc_url=None, swagger_ui_oauth2_redirect_url=None)
    install_docs(app)  # served offline, like the daemon's
    app.state.token = token
    app.state.lab = lab

    def presented(request: Request) -> str | None:
        return (bearer(request.headers.get("authorization"))
                or request.headers.get(HEADER_NAME) or request.cookies.get(COOKIE_NAME)
                or request.query_params.get("token"))

    def require_token(request: Request) -> None:
        candidate = presented(request)
        if candidate is None:
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "this request changes state and "
                                "needs the hub's access token", {"WWW-Authenticate": "Bearer"})
        if not token_matches(candidate, token):
            raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong access token")

    token_dep = Depends(require_token)

    def rig_name(rig: str) -> str:
        if not RIG_ID_RE.match(rig):
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no rig {rig!r}: rig ids are "
                                "letters, digits, '-' and '_'")
        return rig

    @app.get("/api/health")
    async def health() -> dict[str, Any]:
        return {"ok": True, "version": __version__, "nats": lab.link.up.is_set()}

    @app.get("/api/rigs")
    async def rigs() -> list[dict[str, Any]]:
        """Every rig the bucket has told of: ``presence`` live, dead or stopped, its state,
        e-stop, trial (with progress) and campaign, its last events."""
        return lab.rig_list()

    @app.get("/api/stats")
    async def stats() -> dict[str, Any]:
        return lab.stats()

    @app.post("/api/rigs/{rig}/campaigns", dependencies=[token_dep], status_code=201)
    async def start_campaign(rig: str,
                             body: Annotated[dict[str, Any] | None, Body()] = None) -> Response:
        """Start a campaign on that rig: the rig validates it as REST does (422 the same)."""
        return _reply_response(await lab.command(rig_name(rig), "campaign_start", body or {}))

    @app.post("/api/rigs/{rig}/stop", openapi_extra={"requestBody": {
        "required": False, "content": {"application/json": {"schema": {
            "type": "object", "properties": {"via": {"type": "string", "maxLength": 64}}}}}}})
    async def stop(rig: str, request: Request) -> Response:
        """The rig's e-stop; no token, as the daemon's own STOP. Its body is an optional note
        (``{"via": ...}``): any other body (not JSON, another schema, over 1 kB) is ignored
        and the answer says so; the STOP goes through."""
        via, note = _stop_via(await request.body())
        if getattr(request.state, "estop_body_dropped", 0):
            via, note = "hub", " (its body was ignored: over 1 kB)"
        reply = await lab.command(rig_name(rig), "estop", {"by": "cdmsense hub", "via": via})
        body = reply.get("body")
        if note and isinstance(body, dict):
            reply = {**reply, "body": {**body, "detail": f"{body.get('detail') or ''}{note}"}}
        return _reply_response(reply)

    @app.post("/api/rigs/{rig}/cmd/{verb}", dependencies=[token_dep])
    async def command(rig: str, verb: str,
                      body: Annotated[dict[str, Any] | None, Body()] = None) -> Response:
        if verb not in COMMANDS:
            raise HTTPException(status.HTTP_404_NOT_FOUND,
                                f"no command {verb!r}; commands: {', '.join(COMMANDS)}")
        return _reply_response(await lab.command(rig_name(rig), verb, body))

    @app.get("/api/archives")
    async def archives() -> list[dict[str, Any]]:
        """Every archive in the object store: rig, kind, id, state, rows, bytes, SHA-256."""
        return await lab.archives()

    @app.get("/api/archives/{name:path}", response_class=FileResponse,
             responses={200: {"content": {"application/zip": {}}}})
    async def archive(name: str) -> Response:
        from nats.js.errors import NotFoundError

        path = await asyncio.to_thread(_temporary_file)
        try:
            await lab.fetch(name, path)
        except (NotFoundError, LookupError) as exc:
            await asyncio.to_thread(path.unlink, missing_ok=True)
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no archive {name!r}") from exc
        except BaseException:
            path.unlink(missing_ok=True)  # cancelled: no await may run now
            raise
        return FileResponse(path, media_type="application/zip",
                            filename=name.replace("/", "_"),
                            background=BackgroundTask(path.unlink, missing_ok=True))

    @app.get("/", include_in_schema=False, response_model=None)
    async def page(token_q: Annotated[str | None, Query(alias="token")] = None) -> Response:
        if token_q is not None:
            if not token_matches(token_q, token):
                return JSONResponse({"detail": "wrong access token in the URL"},
                                    status_code=403)
            response = RedirectResponse("/", status_code=303)
            response.set_cookie(COOKIE_NAME, token, httponly=True, samesite="strict",
                                path="/")
            return response
        index = web_dir / "index.html"
        if not index.is_file():
            return JSONResponse({"detail": f"hub page not found in {web_dir}"},
                                status_code=404)
        return FileResponse(index)

    if web_dir.is_dir():
        app.mount("/static", StaticFiles(directory=web_dir), name="static")

    app.add_middleware(BodyGuard, limit=lambda path, kind: BODY_BYTES, is_estop=_is_estop)
    if not settings.loopback_only:
        @app.middleware("http")
        async def remote_token(request: Request, call_next: Any) -> Response:
            # Off loopback every route but health needs the token (the page sets the cookie).
            if request.url.path not in OPEN_PATHS and not (
                    request.url.path == "/" and "token" in request.query_params) \
                    and not token_matches(presented(request), token):
                return JSONResponse({"detail": "this hub is reachable off this machine: every "
                                               "request needs the access token"},
                                    status_code=401)
            response: Response = await call_next(request)
            return response
    app.add_middleware(OriginGuard, settings=settings)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts(settings))
    app.add_middleware(SecurityHeaders, docs_paths=PAGE_PATHS)
    return app
