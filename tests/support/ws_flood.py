"""A WebSocket client's ping flood, for tests of a daemon that must not buffer the pongs."""

from __future__ import annotations

import os
import socket
import struct
import time


def masked_ping(payload: bytes) -> bytes:
    """A client's PING frame (FIN, opcode 9, masked as every client frame must be)."""
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return struct.pack("!BB", 0x89, 0x80 | len(payload)) + mask + masked


def flood_pings(sock: socket.socket, total: int, deadline_s: float,
                stall_s: float = 0.5) -> int:
    """Send 125-byte pings on the upgraded ``sock`` until ``total`` bytes went out, the peer
    took none for ``stall_s`` (it stopped reading), ``deadline_s`` passed or the peer closed
    the connection; the bytes sent."""
    chunk = masked_ping(b"p" * 125) * 8192  # 1 MiB of pings
    sock.setblocking(False)
    sent = offset = 0
    now = time.monotonic()
    deadline, progress = now + deadline_s, now
    while sent < total and now < deadline and now - progress < stall_s:
        try:
            n = sock.send(chunk[offset:])
        except BlockingIOError:  # the peer reads no more of it, for now
            time.sleep(0.005)
            now = time.monotonic()
            continue
        except (ConnectionResetError, BrokenPipeError):  # closed by the peer meanwhile
            break
        sent += n
        offset = (offset + n) % len(chunk)
        now = progress = time.monotonic()
    return sent
