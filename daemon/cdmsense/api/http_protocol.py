"""The connection protocol the daemon's server runs: deadlines for receiving a request
(slowloris), and the hand-over of ``/ws/shape`` upgrades to the daemon's own stream server.

:class:`GuardedHttpProtocol` is an :class:`asyncio.Protocol` placed in front of uvicorn's h11
protocol. It talks to that protocol only through the :class:`asyncio.Protocol` interface
(``connection_made``, ``data_received``, ...), and follows each request with an h11 connection
of its own, fed the same bytes, through h11's public API: nothing of uvicorn's inside is read
or changed, so a uvicorn release cannot break it silently (uvicorn is pinned in the lock files
all the same, and ``tests/security`` attacks what this module promises).

Deadlines: uvicorn bounds the idle time between requests (``timeout_keep_alive``, cancelled by
the first byte that arrives) but has no deadline for a request's head or body; 200 connections
that trickled header bytes stayed open for minutes. Here a request's head must be complete
within ``header_timeout_s`` of the connection opening or of the request's first byte, and its
body within ``body_timeout_s`` of its head; otherwise the connection is closed. A request that
was received in full is never cut off, however long its answer takes (streams, MJPEG), and a
WebSocket upgrade leaves the deadlines behind.

Hand-over: the first request of a connection is held until its head is complete (uvicorn
could do nothing with it before either). If ``takeover`` claims it (``GET /ws/shape`` with an
upgrade), the connection goes to the protocol ``takeover`` returns, with the bytes received so
far, and uvicorn never sees it; otherwise everything goes to uvicorn, unchanged.

Connection cap: uvicorn's ``limit_concurrency`` answers 503 to every request once that many
connections are open, the e-stop's too, and counts but never refuses WebSocket upgrades, so
idle ``/ws/events`` sockets (no token needed on loopback) could make ``POST /api/rig/stop``
answer 503. Here at most ``max_connections`` connections are given to uvicorn: beyond that a
first request is answered 503 and closed, WebSocket upgrades included, but the e-stop, which
goes through into :data:`ESTOP_RESERVE_CONNECTIONS` more that uvicorn is configured to allow.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any, ClassVar

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from cdmsense.api.headers import COMMON_HEADERS

log = logging.getLogger(__name__)

ESTOP_RESERVE_CONNECTIONS = 32
"""Connections beyond ``max_connections`` kept for the e-stop alone (uvicorn's limit is the
sum: see :func:`uvicorn_connection_limit`)."""
ESTOP_TARGET = b"/api/rig/stop"


def _answer(status: bytes, detail: bytes, *extra: bytes) -> bytes:
    """A whole HTTP/1.1 answer (JSON ``{"detail": ...}``) with the security headers, closing."""
    body = b'{"detail":"' + detail + b'"}'
    return b"".join((
        b"HTTP/1.1 " + status + b"\r\ncontent-type: application/json\r\nconnection: close\r\n",
        *extra,
        b"content-security-policy: default-src 'none'; frame-ancestors 'none'\r\n",
        *(name + b": " + value + b"\r\n" for name, value in COMMON_HEADERS),
        b"content-length: " + str(len(body)).encode() + b"\r\n\r\n", body))


_OVER_CAP = _answer(b"503 Service Unavailable",
                    b"too many connections to this daemon; the e-stop is still accepted",
                    b"retry-after: 1\r\n")
_MALFORMED = _answer(b"400 Bad Request", b"malformed HTTP request")

Takeover = Callable[[h11.Request], asyncio.Protocol | None]
"""Given a connection's first request head: the protocol that serves it instead of uvicorn."""


def _no_takeover(request: h11.Request) -> asyncio.Protocol | None:
    return None


class GuardedHttpProtocol(asyncio.Protocol):
    """One connection: deadlines per request, and the first request's hand-over (configured by
    :func:`server_protocol`; uvicorn builds one per connection with its own arguments, which
    go to its h11 protocol untouched)."""

    header_timeout_s: ClassVar[float] = 10.0
    body_timeout_s: ClassVar[float] = 60.0
    takeover: ClassVar[Takeover] = staticmethod(_no_takeover)
    max_connections: ClassVar[int | None] = None
    released: ClassVar[set[GuardedHttpProtocol]] = set()  # given to uvicorn, still open

    def __init__(self, **server_arguments: Any) -> None:
        self._inner: asyncio.Protocol = H11Protocol(**server_arguments)
        self._inner_started = False
        self._transport: asyncio.Transport | None = None
        self._request: h11.Connection | None = h11.Connection(h11.SERVER)
        self._first = True  # the first request: held until its head is complete
        self._held: list[bytes] = []
        self._release_due = False  # the first head is uvicorn's once these bytes are read
        self._deadline: asyncio.TimerHandle | None = None
        self._phase = ""

    # --- asyncio.Protocol ---------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport
        self._arm("headers", self.header_timeout_s)

    def data_received(self, data: bytes) -> None:
        if self._first:
            self._held.append(data)
            self._follow(data)
            return
        if self._follow(data):
            # Not a request HTTP can read (a bad chunk, a second request's bad head): uvicorn
            # would answer its own 400, without the security headers; this one has them.
            assert self._transport is not None
            self._transport.write(_MALFORMED)
            self._transport.close()
            return
        self._inner.data_received(data)

    def eof_received(self) -> bool | None:
        if self._inner_started:
            return self._inner.eof_received()
        return None

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        type(self).released.discard(self)
        if self._inner_started:
            self._inner.connection_lost(exc)

    def pause_writing(self) -> None:
        if self._inner_started:
            self._inner.pause_writing()

    def resume_writing(self) -> None:
        if self._inner_started:
            self._inner.resume_writing()

    # --- following the requests ---------------------------------------------------------------

    def _follow(self, data: bytes) -> bool:
        """Feed our own h11 connection; arm the deadline of the request's phase, or disarm.
        ``True`` when the bytes broke HTTP after the connection was given to uvicorn."""
        conn = self._request
        if conn is None:
            return False  # an upgrade or a broken request: nothing more to follow
        if self._phase == "idle":
            self._arm("headers", self.header_timeout_s)  # the next request's first bytes
        try:
            conn.receive_data(data)
            while True:
                event = conn.next_event()
                if event is h11.NEED_DATA or event is h11.PAUSED:
                    break
                if isinstance(event, h11.Request):
                    if self._first and not self._release_due and self._decide(event):
                        return False
                    self._arm("body", self.body_timeout_s)
                elif isinstance(event, h11.EndOfMessage):
                    self._request_done(conn)
                    conn = self._request
                    if conn is None:
                        break  # an upgrade: nothing more to follow
        except h11.RemoteProtocolError:
            self._stop_following()
            self._release_due = False
            if self._first:
                # Answered here, with the security headers that uvicorn's own 400 lacks
                # (every response carries them); uvicorn never sees the connection.
                self._refuse(_MALFORMED)
                return False
            return True  # the caller answers it so, instead of uvicorn
        if self._first and (self._release_due or self._request is None):
            self._release()  # after the whole of these bytes was read: a bad body in the
        return False         # first packet is answered above, not by uvicorn

    def _request_done(self, conn: h11.Connection) -> None:
        self._disarm()
        if conn.their_state is not h11.DONE:  # MIGHT_SWITCH_PROTOCOL: an upgrade
            self._stop_following()
            return
        # Follow the next request on this connection (pipelined bytes included); its head
        # deadline starts with its first byte (until then uvicorn's keep-alive timeout runs).
        trailing, _ = conn.trailing_data
        self._request = h11.Connection(h11.SERVER)
        if trailing:
            self._arm("headers", self.header_timeout_s)
            self._request.receive_data(trailing)
        else:
            self._phase = "idle"

    def _stop_following(self) -> None:
        self._request = None
        self._disarm()

    def _decide(self, request: h11.Request) -> bool:
        """The first request's head is in: hand the connection over, or release it to
        uvicorn. ``True`` when it was handed over."""
        claimed = type(self).takeover(request)
        if claimed is None:
            if self._over_cap(request):
                self._stop_following()
                self._refuse(_OVER_CAP)
                return True
            self._release_due = True  # released once the bytes of this packet are read
            return False
        self._stop_following()
        transport, held = self._transport, b"".join(self._held)
        self._held = []
        self._first = False
        assert transport is not None
        transport.set_protocol(claimed)
        claimed.connection_made(transport)
        claimed.data_received(held)
        return True

    def _refuse(self, answer: bytes) -> None:
        """Answer the connection's first request here and close it; uvicorn never sees it."""
        self._first = False
        self._held = []
        assert self._transport is not None
        self._transport.write(answer)
        self._transport.close()

    def _over_cap(self, request: h11.Request) -> bool:
        """Whether uvicorn already has ``max_connections`` connections of ours: then only the
        e-stop is let through (into the reserve), never refused for want of a connection."""
        cap = type(self).max_connections
        if cap is None:
            return False
        released = type(self).released
        # A WebSocket upgrade gives the transport to another protocol, so connection_lost never
        # comes here: a connection counts while its transport is open.
        released -= {p for p in released if p._transport is None or p._transport.is_closing()}
        if len(released) < cap:
            return False
        estop = request.method == b"POST" and request.target.split(b"?", 1)[0] == ESTOP_TARGET
        if not estop:
            log.debug("refused a connection: %d connections open, the cap", cap)
        return not estop

    def _release(self) -> None:
        """From now on the connection is uvicorn's: give it what it has missed."""
        self._release_due = False
        type(self).released.add(self)
        self._first = False
        held, self._held = b"".join(self._held), []
        assert self._transport is not None
        self._inner.connection_made(self._transport)
        self._inner_started = True
        if held:
            self._inner.data_received(held)

    # --- the deadline -------------------------------------------------------------------------

    def _arm(self, phase: str, timeout_s: float) -> None:
        if self._phase == phase and self._deadline is not None:
            return  # a deadline, not an idle timer: bytes arriving do not move it
        self._disarm()
        self._phase = phase
        loop = asyncio.get_running_loop()
        self._deadline = loop.call_later(timeout_s, self._expired, phase, timeout_s)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
        self._deadline = None
        self._phase = ""

    def _expired(self, phase: str, timeout_s: float) -> None:
        self._deadline = None
        self._phase = ""
        transport = self._transport
        if transport is None or transport.is_closing() or transport.get_protocol() is not self:
            return
        peer = transport.get_extra_info("peername")
        log.debug("closed a connection from %s: request %s incomplete after %g s", peer, phase,
                  timeout_s)
        transport.close()


def server_protocol(header_timeout_s: float, body_timeout_s: float,
                    takeover: Takeover | None = None,
                    max_connections: int | None = None) -> type[GuardedHttpProtocol]:
    """The protocol class to give ``uvicorn.Config(http=...)``; with ``max_connections``, give
    uvicorn :func:`uvicorn_connection_limit` of it as its ``limit_concurrency``."""
    return type("GuardedHttpProtocol", (GuardedHttpProtocol,), {
        "header_timeout_s": header_timeout_s, "body_timeout_s": body_timeout_s,
        "takeover": staticmethod(takeover or _no_takeover),
        "max_connections": max_connections, "released": set()})


def uvicorn_connection_limit(max_connections: int) -> int:
    """uvicorn's ``limit_concurrency`` for a daemon capped at ``max_connections``: the reserve
    on top is the e-stop's (no other request gets a connection beyond the cap)."""
    return max_connections + ESTOP_RESERVE_CONNECTIONS
