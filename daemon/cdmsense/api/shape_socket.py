"""``/ws/shape`` served by the daemon itself on the websockets library's sans-I/O layer.

The live shape goes to many clients at up to 500 Hz: 100 clients at 200 Hz are 20 000
messages a second, more than the ASGI path (a task switch, a message dict and a library call
per client and message) can carry on a small machine. So the server's connection protocol
(:mod:`cdmsense.api.http_protocol`) hands ``GET /ws/shape`` upgrades to this module, which
owns those connections end to end:

- the handshake is the library's (:class:`websockets.server.ServerProtocol`: request parsing,
  ``Sec-WebSocket-Accept``, refusals), behind the same Host, Origin and token rules as every
  other route (:func:`cdmsense.api.wsauth.refusal`);
- each frame is framed once by the library for all clients (an open server-side
  :class:`websockets.protocol.Protocol`; no extension is negotiated, so the bytes are the same
  for every connection) and written to each ready transport as it is published, with no task
  and no copy per client;
- a client whose transport is paused (its socket full: asyncio's flow control) or whose
  ``max_hz`` holds it back gets the newest ``queue`` frames when it is ready again, and skips
  the older ones: it never slows the daemon or the other clients;
- what clients send is read by the library: pings are answered, a close is completed, and a
  ping every :data:`PING_INTERVAL_S` finds the clients that went away silently.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable
from itertools import count
from typing import Generic, TypeVar
from urllib.parse import parse_qsl, urlsplit

import h11
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.requests import cookie_parser
from websockets.frames import CloseCode, Opcode
from websockets.frames import Frame as WsFrame
from websockets.http11 import Request as WsRequest
from websockets.protocol import Protocol as WsProtocol
from websockets.protocol import Side, State
from websockets.server import ServerProtocol

from cdmsense.api.auth import COOKIE_NAME, host_allowed, token_from
from cdmsense.api.wsauth import Refusal, refusal
from cdmsense.config import Settings
from cdmsense.shape import ShapeFrame

log = logging.getLogger(__name__)

T = TypeVar("T")

PATH = "/ws/shape"
MAX_QUEUE = 8
MAX_HZ = 1000.0
PING_INTERVAL_S = 20.0  # a client that answers no ping for this long is closed
CLOSE_GRACE_S = 2.0  # after our close frame, the client has this long to close the TCP side
MAX_CLIENT_MESSAGE_BYTES = 4096  # clients have nothing to say; a large message closes them


class ShapeQuery(BaseModel):
    """The query string of ``/ws/shape`` (the ASGI route reads the same two parameters)."""

    model_config = ConfigDict(extra="ignore")  # ``token`` is read by the admission check

    max_hz: float | None = Field(None, gt=0, le=MAX_HZ,
                                 description="at most this many frames a second, the newest")
    queue: int = Field(2, ge=1, le=MAX_QUEUE, description="frames kept for a slow client")


class ShapeClientReport(BaseModel):
    """One connected ``/ws/shape`` client, as ``GET /api/shape`` lists it."""

    id: int
    peer: str
    queue: int
    max_hz: float | None
    nodelay: bool = Field(description="Nagle is off on its socket")
    direct: bool = Field(description="served by the daemon's own server (frames written to "
                                     "its socket as they are published), not through ASGI")
    connected_at: float = Field(description="unix time, s")
    sent: int
    skipped: int = Field(description="frames replaced by newer ones before they were sent")
    pending: int


def is_shape_upgrade(request: h11.Request) -> bool:
    """``GET /ws/shape`` asking for a WebSocket."""
    if request.method != b"GET" or urlsplit(request.target.decode("latin-1")).path != PATH:
        return False
    headers = {name: value.lower() for name, value in request.headers}
    return headers.get(b"upgrade") == b"websocket"


def set_nodelay(transport: asyncio.BaseTransport) -> bool:
    """Turn Nagle off; ``True`` when the socket is TCP and took it. asyncio sets it on sockets
    it accepts, but not on a listener handed over pre-bound (uvicorn --workers, gunicorn)."""
    sock = transport.get_extra_info("socket")
    if sock is None or sock.family not in (socket.AF_INET, socket.AF_INET6):
        return False
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return bool(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
    except OSError:
        return False


class ShapeClient(Generic[T]):
    """What every ``/ws/shape`` client keeps, on either path: its query, counters, and the
    newest ``queue`` frames (``T``: framed bytes, or frames) waiting for it."""

    def __init__(self, ident: int, peer: str, query: ShapeQuery, *, direct: bool,
                 nodelay: bool) -> None:
        self.id = ident
        self.peer = peer
        self.query = query
        self.direct = direct
        self.nodelay = nodelay
        self.connected_at = time.time()
        self.sent = 0
        self.skipped = 0
        self.pending: deque[T] = deque(maxlen=query.queue)
        self._interval_s = 0.0 if query.max_hz is None else 1.0 / query.max_hz
        self._next_at = 0.0

    def keep(self, item: T) -> None:
        """Queue ``item``; a full queue gives its oldest frame up to it."""
        if len(self.pending) == self.query.queue:
            self.skipped += 1
        self.pending.append(item)

    def wait_s(self) -> float:
        """How long ``max_hz`` holds the next frame back (0: send now)."""
        return max(0.0, self._next_at - time.monotonic())

    def counted(self) -> None:
        """One frame sent: count it, and start the ``max_hz`` interval."""
        self.sent += 1
        if self._interval_s:
            self._next_at = time.monotonic() + self._interval_s

    def report(self) -> ShapeClientReport:
        return ShapeClientReport(id=self.id, peer=self.peer, queue=self.query.queue,
                                 max_hz=self.query.max_hz, nodelay=self.nodelay,
                                 direct=self.direct, connected_at=self.connected_at,
                                 sent=self.sent, skipped=self.skipped,
                                 pending=len(self.pending))


class SocketShapeClient(ShapeClient[bytes]):
    """A client of the daemon's own server: frames straight to its transport while it keeps
    up, else the newest ``queue`` of them kept until it is ready (its transport resumed, its
    ``max_hz`` allows)."""

    def __init__(self, ident: int, peer: str, query: ShapeQuery, transport: asyncio.Transport,
                 nodelay: bool) -> None:
        super().__init__(ident, peer, query, direct=True, nodelay=nodelay)
        self.transport = transport
        self.paused = False
        self._timer: asyncio.TimerHandle | None = None

    def offer(self, data: bytes) -> None:
        """A new frame, framed: written now if the client is ready, else queued."""
        if not self.paused and not self.pending and not self.wait_s():
            self._write(data)
            return
        self.keep(data)
        self._flush()

    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        self.paused = False
        self._flush()

    def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self.pending.clear()

    def _flush(self) -> None:
        while self.pending and not self.paused and not self.transport.is_closing():
            wait_s = self.wait_s()
            if wait_s > 0:
                if self._timer is None:
                    self._timer = asyncio.get_running_loop().call_later(wait_s, self._tick)
                return
            self._write(self.pending.popleft())

    def _tick(self) -> None:
        self._timer = None
        self._flush()

    def _write(self, data: bytes) -> None:
        self.transport.write(data)
        self.counted()


class ShapeSocketServer:
    """The owned ``/ws/shape`` server: admission, the clients, the fan-out.

    :meth:`claim` is the connection protocol's ``takeover``; :meth:`start` and :meth:`stop`
    bracket the app's lifetime (stop closes every client with 1001, going away).
    """

    def __init__(self, settings: Settings, token: str,
                 add_sink: Callable[[Callable[[ShapeFrame], None]], Callable[[], None]],
                 max_clients: int | None = None) -> None:
        self.settings = settings
        self.token = token
        self.max_clients = max_clients or settings.max_connections
        self.clients: dict[int, SocketShapeClient] = {}
        self._connections: set[ShapeSocket] = set()
        self._add_sink = add_sink
        self._remove_sink: Callable[[], None] | None = None
        self._ids = count(1)
        self._encoder = WsProtocol(Side.SERVER, state=State.OPEN)
        self.frames_framed = 0

    # --- lifetime -----------------------------------------------------------------------------

    def start(self) -> None:
        if self._remove_sink is None:
            self._remove_sink = self._add_sink(self._publish)

    def stop(self) -> None:
        if self._remove_sink is not None:
            self._remove_sink()
            self._remove_sink = None
        for connection in tuple(self._connections):
            connection.close(CloseCode.GOING_AWAY, "daemon stopping")

    @property
    def running(self) -> bool:
        return self._remove_sink is not None

    def claim(self, request: h11.Request) -> asyncio.Protocol | None:
        """The connection protocol's ``takeover``: a ``/ws/shape`` upgrade is ours."""
        if not self.running or not is_shape_upgrade(request):
            return None
        return ShapeSocket(self)

    # --- clients ------------------------------------------------------------------------------

    def new_id(self) -> int:
        return next(self._ids)

    def admit(self, request: WsRequest) -> tuple[ShapeQuery | None, Refusal | None]:
        """The query, or why the client may not connect (Host, Origin, token, query, room)."""
        headers = request.headers
        if not host_allowed(headers.get("Host"), self.settings):
            return None, Refusal(400, "Invalid host header")
        split = urlsplit(request.path)
        query = dict(parse_qsl(split.query))
        cookies = cookie_parser(headers.get("Cookie", ""))
        presented = token_from(headers.get, cookies.get(COOKIE_NAME), query.get("token"))
        refused = refusal(headers.get("Origin"), headers.get("Sec-Fetch-Site"),
                          headers.get("Host"), presented, self.settings, self.token,
                          need_token=False)
        if refused is not None:
            return None, refused
        try:
            parsed = ShapeQuery.model_validate(query)
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                                 for e in exc.errors(include_url=False))
            return None, Refusal(400, f"invalid query: {problems}")
        if len(self.clients) >= self.max_clients:
            return None, Refusal(503, f"{self.max_clients} /ws/shape clients already")
        return parsed, None

    def add(self, connection: ShapeSocket, client: SocketShapeClient) -> None:
        self._connections.add(connection)
        self.clients[client.id] = client

    def remove(self, connection: ShapeSocket) -> None:
        self._connections.discard(connection)
        if connection.client is not None:
            connection.client.stop()
            self.clients.pop(connection.client.id, None)

    def reports(self) -> list[ShapeClientReport]:
        return [c.report() for c in self.clients.values()]

    # --- the fan-out --------------------------------------------------------------------------

    def _publish(self, frame: ShapeFrame) -> None:
        """Called by the stream as it publishes: frame once, write to every client."""
        if not self.clients:
            return
        self._encoder.send_text(frame.text.encode())
        data = b"".join(self._encoder.data_to_send())
        self.frames_framed += 1
        for client in tuple(self.clients.values()):
            client.offer(data)


class ShapeSocket(asyncio.Protocol):
    """One ``/ws/shape`` connection: the library's protocol between the socket and the client."""

    def __init__(self, server: ShapeSocketServer) -> None:
        self.server = server
        self.ws = ServerProtocol(extensions=None, max_size=MAX_CLIENT_MESSAGE_BYTES, logger=log)
        self.transport: asyncio.Transport | None = None
        self.client: SocketShapeClient | None = None
        self._ping: asyncio.TimerHandle | None = None
        self._pong_due = False
        self._closer: asyncio.TimerHandle | None = None

    # --- asyncio.Protocol ---------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        self.ws.receive_data(data)
        self._handle(self.ws.events_received())

    def eof_received(self) -> bool | None:
        self.ws.receive_eof()
        self._send_pending()
        return None

    def connection_lost(self, exc: Exception | None) -> None:
        for timer in (self._ping, self._closer):
            if timer is not None:
                timer.cancel()
        self._ping = self._closer = None
        self.server.remove(self)

    def pause_writing(self) -> None:
        # A client we cannot write to is not read either: each of its pings would queue a pong
        # here, in memory, without bound (a client flooding pings and reading nothing grew
        # the daemon by what it sent); its bytes wait in its socket, and TCP holds it back.
        if self.transport is not None:
            self.transport.pause_reading()
        if self.client is not None:
            self.client.pause()

    def resume_writing(self) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.resume_reading()
        if self.client is not None:
            self.client.resume()

    # --- the library's events -----------------------------------------------------------------

    def _handle(self, events: Iterable[object]) -> None:
        for event in events:
            if isinstance(event, WsRequest):
                self._handshake(event)
            elif isinstance(event, WsFrame) and event.opcode is Opcode.PONG:
                self._pong_due = False
        self._send_pending()

    def _handshake(self, request: WsRequest) -> None:
        query, refused = self.server.admit(request)
        if refused is not None or query is None:
            why = refused or Refusal(400, "refused")
            self.ws.send_response(self.ws.reject(why.http_status, why.reason + "\n"))
            self._close_soon()
            return
        response = self.ws.accept(request)  # the library checks the handshake itself
        self.ws.send_response(response)
        if response.status_code != 101:
            self._close_soon()
            return
        transport = self.transport
        assert transport is not None
        peer = transport.get_extra_info("peername")
        self.client = SocketShapeClient(
            self.server.new_id(), f"{peer[0]}:{peer[1]}" if peer else "?", query, transport,
            set_nodelay(transport))
        self.server.add(self, self.client)
        self._ping = asyncio.get_running_loop().call_later(PING_INTERVAL_S, self._keepalive)

    def _keepalive(self) -> None:
        if self._pong_due:
            self.close(CloseCode.INTERNAL_ERROR, "keepalive ping timeout")
            return
        self._pong_due = True
        self.ws.send_ping(b"cdmsense")
        self._send_pending()
        self._ping = asyncio.get_running_loop().call_later(PING_INTERVAL_S, self._keepalive)

    def close(self, code: int, reason: str) -> None:
        """Close with ``code`` (the daemon stopping, a client gone silent)."""
        if self.ws.state is State.OPEN:
            self.ws.send_close(code, reason)
        self._send_pending()
        self._close_soon()

    def _close_soon(self) -> None:
        """Close the socket after :data:`CLOSE_GRACE_S` unless the client closes it first.

        Aborted, not closed: a close waits for what is buffered to be sent, which a client that
        reads nothing never lets happen (its connection stayed open for good)."""
        if self.transport is not None and self._closer is None:
            self._closer = asyncio.get_running_loop().call_later(CLOSE_GRACE_S,
                                                                 self.transport.abort)

    def _send_pending(self) -> None:
        transport = self.transport
        if transport is None or transport.is_closing():
            return
        for chunk in self.ws.data_to_send():
            if chunk:
                transport.write(chunk)
            elif transport.can_write_eof():  # the library's end of the stream
                transport.write_eof()
            else:
                transport.close()
                return
        if self.ws.close_expected():
            self._close_soon()
