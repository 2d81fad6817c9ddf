"""ASGI guards in front of every route: body size limit, and the token for remote clients."""

from __future__ import annotations

import contextlib
import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from cdmsense.api.auth import COOKIE_NAME, HEADER_NAME, bearer, token_matches


async def _reject(send: Send, code: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": code,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


class BodySizeLimit:
    """413 for request bodies over ``max_bytes``, whether announced or streamed."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope["headers"]:
            if name == b"content-length" and value.isdigit() and int(value) > self.max_bytes:
                await _reject(send, 413, f"request body over the limit of {self.max_bytes} bytes")
                return
        seen = 0
        too_big = False

        async def counted() -> Message:
            nonlocal seen, too_big
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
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
            await self.app(scope, counted, guarded)
        if too_big and not started:
            await _reject(send, 413, f"request body over the limit of {self.max_bytes} bytes")


class _TooBig(Exception):
    pass


class RemoteTokenGuard:
    """When bound off loopback, every HTTP route but ``/api/health`` needs the token."""

    OPEN_PATHS = ("/api/health",)

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] in self.OPEN_PATHS:
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
        cookies = dict(
            part.strip().split("=", 1)
            for part in headers.get("cookie", "").split(";")
            if "=" in part
        )
        raw_query = scope.get("query_string", b"").decode("latin-1")
        query = dict(kv.split("=", 1) for kv in raw_query.split("&") if "=" in kv)
        candidate = (bearer(headers.get("authorization")) or headers.get(HEADER_NAME)
                     or cookies.get(COOKIE_NAME) or query.get("token"))
        if not token_matches(candidate, self.token):
            await _reject(send, 401, "this daemon is reachable off this machine: every request "
                                     "needs the access token")
            return
        await self.app(scope, receive, send)
