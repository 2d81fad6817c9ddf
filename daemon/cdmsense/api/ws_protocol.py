"""uvicorn's sans-I/O WebSocket protocol (``/ws/events``), not read while it cannot be written.

uvicorn answers each ping with a pong written to the transport at once, and reads on while the
transport is full: a client that reads nothing and sends pings as fast as it can makes the
daemon buffer a pong for each of them, in memory, without bound (32 MB of pings grew it by as
much; ``tests/faults/test_ws_ping_flood.py``). Here a pong written while the transport is over
its high-water mark holds the reading too, until the transport drains; the client's bytes wait
in its own socket and TCP holds it back. (``/ws/shape`` is the daemon's own server and does the
same itself, :mod:`cdmsense.api.shape_socket`.)

A client that answers no keepalive ping is closed by uvicorn with ``transport.close()``, which
first sends what is buffered: to a client that reads nothing, never, so the connection (and
its descriptor, and its place under the connection cap) stayed. It is aborted after
:data:`CLOSE_GRACE_S` if it has not closed by then.
"""

from __future__ import annotations

import asyncio

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

CLOSE_GRACE_S = 2.0  # after the keepalive's close, the client has this long to take it


class FlowControlledWebSocketProtocol(WebSocketsSansIOProtocol):
    """:class:`WebSocketsSansIOProtocol` whose reading waits while its writing does."""

    def handle_ping(self) -> None:
        super().handle_ping()
        # uvicorn may resume reading when the app takes a message; the next ping pauses it
        # again, so at most one read's worth of pongs is buffered beyond the mark.
        if not self.writable.is_set() and not self.transport.is_closing():
            self.transport.pause_reading()

    def pause_writing(self) -> None:
        super().pause_writing()
        self.transport.pause_reading()

    def resume_writing(self) -> None:
        super().resume_writing()
        # uvicorn's own hold (a message waiting for the app) stays; else read again.
        if not self.read_paused and not self.transport.is_closing():
            self.transport.resume_reading()

    def keepalive_timeout(self) -> None:
        super().keepalive_timeout()
        asyncio.get_running_loop().call_later(CLOSE_GRACE_S, self._abort_if_open)

    def _abort_if_open(self) -> None:
        self.transport.abort()  # nothing once the connection is closed
