"""ASGI guards in front of every route: where a request may come from, how big its body may be,
and the token for remote clients. Each refuses before the route (or FastAPI's body parsing) runs.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from urllib.parse import parse_qsl

from starlette.requests import cookie_parser
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from cdmsense.api.auth import COOKIE_NAME, browser_request_allowed, token_from, token_matches
from cdmsense.api.jsonbounds import JsonBounds, JsonProblem, check_json
from cdmsense.config import Settings

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

ESTOP_PATH = "/api/rig/stop"
ESTOP_BODY_BYTES = 1024
"""The e-stop's optional body (``{"via": ...}``) is a note, never a reason to refuse it: a body
over this size, or one that is not JSON, is dropped and the STOP goes through."""

BodyLimit = Callable[[str, str], int]
"""``(path, media type) -> bytes``: how large a request body may be on that route."""


async def _reject(send: Send, code: int, detail: object) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": code,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope["headers"]:
        if key == name:
            return str(value.decode("latin-1"))
    return None


def media_type(scope: Scope) -> str:
    return (_header(scope, b"content-type") or "").split(";")[0].strip().lower()


def _is_json(kind: str) -> bool:
    # What FastAPI parses as JSON: no content type at all, application/json, application/*+json.
    return kind == "" or kind == "application/json" or (
        kind.startswith("application/") and kind.endswith("+json"))


class OriginGuard:
    """403 for a state-changing request (any method but GET, HEAD, OPTIONS) that a browser sent
    from another origin, by ``Origin`` or else ``Sec-Fetch-Site`` (DESIGN §7; the rule is the
    WebSocket's). Without either header (curl, scripts) the token alone decides. This is what
    stops cross-site request forgery from another port of the same host, which ``SameSite``
    cookies let through; it covers the e-stop too, which the dashboard sends from its origin.
    """

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        origin = _header(scope, b"origin")
        if not browser_request_allowed(origin, _header(scope, b"sec-fetch-site"),
                                       _header(scope, b"host"), self.settings):
            where = f"origin {origin}" if origin is not None else "another site"
            await _reject(send, 403, f"cross-origin request refused: a page from {where} may "
                                     "not change this daemon's state; use the dashboard "
                                     "itself, or a client that sends no Origin")
            return
        await self.app(scope, receive, send)


class BodyGuard:
    """Request bodies limited per route before anything parses them; JSON bodies bounded.

    Over the route's limit, announced (``Content-Length``) or streamed (chunked), is a 413
    naming the limit. A JSON body within it is parsed once here and checked against
    :class:`~cdmsense.api.jsonbounds.JsonBounds` (422 naming where it went over), then handed
    on unchanged; multipart uploads are passed through as they arrive, counted.
    """

    def __init__(self, app: ASGIApp, limit: BodyLimit, bounds: JsonBounds | None = None,
                 is_estop: Callable[[str], bool] | None = None) -> None:
        self.app = app
        self.limit = limit
        self.bounds = bounds or JsonBounds()
        # Which paths are an e-stop, whose body is never a reason to refuse (the hub's are
        # /api/rigs/{rig}/stop).
        self.is_estop = is_estop or ESTOP_PATH.__eq__

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if self.is_estop(scope["path"]) and scope["method"] not in SAFE_METHODS:
            await _estop_body(self.app, scope, receive, send)
            return
        kind = media_type(scope)
        limit = self.limit(scope["path"], kind)
        announced = _header(scope, b"content-length")
        if announced is not None and announced.strip().isdigit() and int(announced) > limit:
            await _reject(send, 413, f"request body over the limit of {limit} bytes")
            return
        if scope["method"] in SAFE_METHODS or kind == "multipart/form-data":
            await _counted(self.app, scope, receive, send, limit)
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away before its body was complete
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await _reject(send, 413, f"request body over the limit of {limit} bytes")
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        if body and _is_json(kind):
            problem = None
            try:
                problem = check_json(json.loads(body), self.bounds)
            except UnicodeDecodeError as exc:  # FastAPI's answer: a bare 400 "error parsing"
                problem = JsonProblem("json_invalid", (), "the body is not JSON text: byte "
                                      f"0x{body[exc.start]:02x} at position {exc.start} is "
                                      f"not {exc.encoding}")
            except ValueError:  # not JSON: FastAPI's own 422 says so
                pass
            except RecursionError:  # nested deeper than the parser goes
                problem = JsonProblem("json_too_deep", (),
                                      f"nested deeper than {self.bounds.max_depth} levels")
            if problem is not None:
                await _reject(send, 422, [problem.as_error()])
                return
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _estop_body(app: ASGIApp, scope: Scope, receive: Receive, send: Send) -> None:
    """Hand the e-stop at most :data:`ESTOP_BODY_BYTES` of its body, and an empty one when it
    sent more: the route reads what it can and stops the rig whatever it got."""
    chunks: list[bytes] = []
    size = 0
    more = True
    while more and size <= ESTOP_BODY_BYTES:
        message = await receive()
        if message["type"] != "http.request":
            break  # the client went away: the STOP still goes through
        chunk = message.get("body", b"")
        size += len(chunk)
        chunks.append(chunk)
        more = message.get("more_body", False)
    body = b"".join(chunks) if size <= ESTOP_BODY_BYTES else b""
    if size > ESTOP_BODY_BYTES:
        scope.setdefault("state", {})["estop_body_dropped"] = size
    handed = False

    async def once() -> Message:
        nonlocal handed
        if not handed:
            handed = True
            return {"type": "http.request", "body": body, "more_body": False}
        return {"type": "http.disconnect"}

    await app(scope, once, send)


async def _counted(app: ASGIApp, scope: Scope, receive: Receive, send: Send, limit: int) -> None:
    """Pass a body through as it arrives; 413 once more than ``limit`` bytes came."""
    seen = 0
    too_big = False

    async def counted() -> Message:
        nonlocal seen, too_big
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                too_big = True
                raise _TooBig
        return message

    started = False

    async def guarded(message: Message) -> None:
        # FastAPI turns the error a cut-off body raises into its own 400; answer 413 instead.
        nonlocal started
        if too_big:
            return
        started = started or message["type"] == "http.response.start"
        await send(message)

    with contextlib.suppress(_TooBig):
        await app(scope, counted, guarded)
    if too_big and not started:
        await _reject(send, 413, f"request body over the limit of {limit} bytes")


class _TooBig(Exception):
    pass


class RemoteTokenGuard:
    """When bound off loopback, every HTTP route but ``/api/health`` needs the token.

    The token is compared after URL-decoding (a ``?token=`` that a client percent-encoded is
    the same token), like everywhere else in the API.
    """

    OPEN_PATHS = ("/api/health",)

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] in self.OPEN_PATHS:
            await self.app(scope, receive, send)
            return
        query = dict(parse_qsl(scope.get("query_string", b"").decode("latin-1")))
        cookies = cookie_parser(_header(scope, b"cookie") or "")
        candidate = token_from(lambda name: _header(scope, name.encode()),
                               cookies.get(COOKIE_NAME), query.get("token"))
        if not token_matches(candidate, self.token):
            await _reject(send, 401, "this daemon is reachable off this machine: every request "
                                     "needs the access token")
            return
        await self.app(scope, receive, send)
