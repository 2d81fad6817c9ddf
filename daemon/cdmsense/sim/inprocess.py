"""An in-process transport to the twin: a port opener for unit tests and fast dataset runs.

:class:`InProcessPortOpener` satisfies ``cdmsense.rig.port.PortOpener`` and its ports satisfy
``Port`` (structurally: the twin sits below the rig link in the layer contract and does not
import it). Bytes cross in memory, through bounded buffers; with ``MonotonicClock(scale=...)``
the whole twin runs sped up. Like an Arduino, the firmware reboots when a port is opened (DTR: an
external reset, its counts kept) and on replug (``replug="power"`` by default: a USB-powered board
restarts from power-on, its counts at 0; ``"dtr"``: a board with its own supply, reset again as
the port opens), so a fresh port starts with HELLO.

The exception a closed port raises is injectable: the composition root passes
``cdmsense.rig.port.PortClosed`` so the rig link sees exactly the error a real port gives; the
default :class:`TwinPortClosed` is an ``OSError`` as well.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from cdmsense.clock import Clock
from cdmsense.sim.driver import FirmwareDriver, cancel_and_wait
from cdmsense.sim.firmware import (
    REPLUG_CAUSES,
    REPLUG_KINDS,
    ReplugKind,
    ResetCause,
    TwinFirmware,
)
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld

TX_BUFFER_BYTES = 1 << 16
READ_CHUNK_BYTES = 4096


class TwinPortClosed(OSError):
    """The in-process port went away (unplugged, replaced by a newer port, or closed)."""


ClosedError = Callable[[str], OSError]


class InProcessPort:
    """One open connection to the twin (``Port``: async read, write, close)."""

    def __init__(self, opener: InProcessPortOpener, closed_error: ClosedError,
                 tx_buffer_bytes: int) -> None:
        self._opener = opener
        self._closed_error = closed_error
        self._buf = bytearray()
        self._limit = tx_buffer_bytes
        self._ready = asyncio.Event()
        self._closed_reason: str | None = None
        self.dropped_bytes = 0

    @property
    def closed(self) -> bool:
        return self._closed_reason is not None

    async def read(self) -> bytes:
        """The next chunk of device bytes (at least one); raises the closed error when gone."""
        while not self._buf:
            if self._closed_reason is not None:
                raise self._closed_error(self._closed_reason)
            self._ready.clear()
            await self._ready.wait()
        if self._closed_reason is not None:
            raise self._closed_error(self._closed_reason)
        chunk = bytes(self._buf[:READ_CHUNK_BYTES])
        del self._buf[:READ_CHUNK_BYTES]
        return chunk

    async def write(self, data: bytes) -> None:
        """Send host bytes to the firmware; raises the closed error when gone."""
        if self._closed_reason is not None:
            raise self._closed_error(self._closed_reason)
        self._opener.driver.feed(data)
        await asyncio.sleep(0)

    async def close(self) -> None:
        self._shut("port closed")
        self._opener._forget(self)

    def _deliver(self, data: bytes) -> None:
        room = self._limit - len(self._buf)
        if len(data) > room:  # no reader keeping up: a UART would drop these too
            self.dropped_bytes += len(data) - room
            data = data[:room]
        self._buf += data
        self._ready.set()

    def _shut(self, reason: str) -> None:
        if self._closed_reason is None:
            self._closed_reason = reason
        self._ready.set()


class InProcessPortOpener:
    """Opens :class:`InProcessPort` objects onto one running :class:`FirmwareDriver`.

    :meth:`run` must be running (it is the driver's loop) for the firmware to answer.
    """

    def __init__(
        self,
        driver: FirmwareDriver,
        *,
        reset_on_open: bool = True,
        reset_on_replug: bool = True,
        replug: ReplugKind = "power",
        closed_error: ClosedError = TwinPortClosed,
        tx_buffer_bytes: int = TX_BUFFER_BYTES,
    ) -> None:
        if replug not in REPLUG_KINDS:
            raise ValueError(f"replug {replug!r} is not one of {', '.join(REPLUG_KINDS)}")
        self.driver = driver
        self.description = "in-process digital twin"
        self.reset_on_open = reset_on_open
        self.reset_on_replug = reset_on_replug
        self.replug_kind: ReplugKind = replug
        self._closed_error = closed_error
        self._tx_limit = tx_buffer_bytes
        self._port: InProcessPort | None = None
        self._plugged = True
        self.opens = 0

    @property
    def plugged(self) -> bool:
        return self._plugged

    async def open(self) -> InProcessPort:
        """A fresh port (closing any older one); ``FileNotFoundError`` while unplugged."""
        if not self._plugged:
            raise FileNotFoundError(f"{self.description} is unplugged")
        if self._port is not None:
            self._port._shut("replaced by a newer port")
        if self.reset_on_open:
            self.driver.reset_firmware()
        self._port = InProcessPort(self, self._closed_error, self._tx_limit)
        self.opens += 1
        self.driver.feed(b"")  # wake the driver so the boot output goes out now
        return self._port

    async def run(self) -> None:
        """The firmware driver loop, delivering output to the open port; until cancelled."""
        await self.driver.run(self._deliver)

    def unplug(self) -> None:
        """Pull the cable: the open port fails, and opening fails until :meth:`replug`."""
        self._plugged = False
        if self._port is not None:
            self._port._shut("unplugged")
            self._port = None

    def replug(self, kind: ReplugKind | None = None) -> None:
        """Plug the cable back in: if ``reset_on_replug``, the firmware reboots as ``kind``
        (default: the opener's ``replug``) says."""
        self._plugged = True
        if self.reset_on_replug:
            self.driver.reset_firmware(REPLUG_CAUSES[kind or self.replug_kind])

    def reset_firmware(self, cause: ResetCause = "ext") -> None:
        """Press the reset button (or restart the board for another ``cause``)."""
        self.driver.reset_firmware(cause)
        self.driver.feed(b"")

    def _deliver(self, data: bytes) -> None:
        if self._port is not None:
            self._port._deliver(data)
        # else: nobody is listening and the bytes are lost, as on a real UART

    def _forget(self, port: InProcessPort) -> None:
        if self._port is port:
            self._port = None


@dataclass(frozen=True, slots=True)
class InProcessTwin:
    """A running in-process twin: its world, firmware, driver and port opener."""

    world: TwinWorld
    firmware: TwinFirmware
    driver: FirmwareDriver
    opener: InProcessPortOpener


@contextlib.asynccontextmanager
async def running_inprocess_twin(
    params: TwinParams,
    clock: Clock,
    *,
    closed_error: ClosedError = TwinPortClosed,
    reset_on_open: bool = True,
    replug: ReplugKind = "power",
    tx_buffer_bytes: int = TX_BUFFER_BYTES,
) -> AsyncIterator[InProcessTwin]:
    """Build a twin on ``clock`` and run its driver for the duration of the ``async with``."""
    world = TwinWorld(params, clock)
    firmware = TwinFirmware(world, clock, params)
    driver = FirmwareDriver(firmware, clock)
    opener = InProcessPortOpener(driver, closed_error=closed_error, reset_on_open=reset_on_open,
                                 replug=replug, tx_buffer_bytes=tx_buffer_bytes)
    task = asyncio.create_task(opener.run(), name="sim-inprocess-driver")
    try:
        yield InProcessTwin(world, firmware, driver, opener)
    finally:
        try:
            await cancel_and_wait(task, "in-process twin closing")
        finally:
            opener.unplug()
