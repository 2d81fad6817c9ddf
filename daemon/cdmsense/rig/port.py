"""The narrow byte-stream interface the rig link talks through.

A real serial port (pyserial-asyncio), the twin's in-process transport and anything else that
moves bytes to and from rig firmware implement :class:`Port`; an opener makes a fresh one per
connection attempt, so the link can reconnect without knowing what is behind it.
"""

from __future__ import annotations

from typing import Protocol


class PortClosed(OSError):
    """The port went away (cable pulled, device reset, pseudo-terminal closed)."""


class Port(Protocol):
    async def read(self) -> bytes:
        """The next chunk of bytes (at least one); raises :class:`PortClosed` when gone."""
        ...

    async def write(self, data: bytes) -> None:
        """Send bytes; raises :class:`PortClosed` when gone."""
        ...

    async def close(self) -> None: ...


class PortOpener(Protocol):
    """Opens a fresh :class:`Port`; raises ``OSError`` when the device is not there."""

    description: str

    async def open(self) -> Port: ...
