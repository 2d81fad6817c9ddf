"""A free TCP port of 127.0.0.1 for a server a test starts on a port it must know in advance.

Binding port 0 and closing the socket again leaves a race until the server binds the port: the
kernel hands out ports of its ephemeral range to every ``bind(0)`` and every outgoing
connection, of this process and of the other xdist worker alike. So the port is picked below
the ephemeral range (where the kernel never hands one out by itself), in a slice of its own for
each xdist worker, and never twice in one process.
"""

from __future__ import annotations

import os
import random
import socket
from pathlib import Path

_SLICE = 1000
_FIRST = 10_000
_given: set[int] = set()


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default


def _worker_index() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")  # "gw0", "gw1", ...
    digits = worker.removeprefix("gw")
    return int(digits) if digits.isdigit() else 0


def _bindable(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port() -> int:
    low = _FIRST + _worker_index() * _SLICE
    candidates = [p for p in range(low, low + _SLICE) if p not in _given]
    random.shuffle(candidates)
    if low + _SLICE <= _ephemeral_low():
        for port in candidates:
            if _bindable(port):
                _given.add(port)
                return port
    with socket.socket() as s:  # no room below the ephemeral range: the kernel's choice
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
