"""The coroutine that runs a :class:`TwinFirmware` against a byte transport, on the twin's clock.

A transport hands host bytes to :meth:`FirmwareDriver.feed` (from a reader callback or a port's
``write``) and gives :meth:`FirmwareDriver.run` a sink for the firmware's output. The driver
sleeps on the :class:`~cdmsense.clock.Clock` until the firmware's next deadline or until input
arrives, whichever is first, so a sped-up clock runs the whole twin sped up.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from cdmsense.clock import Clock
from cdmsense.sim.firmware import TwinFirmware

Sink = Callable[[bytes], None]

# Like the Arduino's serial receive buffer (much larger, but finite): more is dropped.
RX_BUFFER_BYTES = 4096


class FirmwareDriver:
    """Owns the firmware's schedule; one :meth:`run` at a time."""

    def __init__(self, firmware: TwinFirmware, clock: Clock,
                 rx_buffer_bytes: int = RX_BUFFER_BYTES) -> None:
        self.firmware = firmware
        self.clock = clock
        self._inbox = bytearray()
        self._rx_limit = rx_buffer_bytes
        self._wake = asyncio.Event()
        self.rx_dropped_bytes = 0

    def feed(self, data: bytes) -> None:
        """Host bytes arrived; bytes beyond the receive buffer are dropped (and counted)."""
        room = self._rx_limit - len(self._inbox)
        if len(data) > room:
            self.rx_dropped_bytes += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        self._inbox += data
        self._wake.set()

    async def run(self, sink: Sink) -> None:
        """Run the firmware forever, sending its output to ``sink``; stops on cancellation."""
        while True:
            self._step(sink)
            delay = self.firmware.next_deadline() - self.clock.now()
            if delay > 0 and not self._inbox:
                await self._wait(delay)
            else:  # behind schedule (a fast clock): still let the rest of the loop run
                await asyncio.sleep(0)

    def _step(self, sink: Sink) -> None:
        if self._inbox:
            data = bytes(self._inbox)
            self._inbox.clear()
            self.firmware.receive(data)
        out = self.firmware.poll()
        if out:
            sink(out)

    async def _wait(self, delay_s: float) -> None:
        self._wake.clear()
        sleeper = asyncio.ensure_future(self.clock.sleep(delay_s))
        waker = asyncio.ensure_future(self._wake.wait())
        try:
            await asyncio.wait({sleeper, waker}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            # Cancel both before awaiting either: if we are being cancelled ourselves, the first
            # await re-raises, and a task not yet cancelled would be left running.
            for task in (sleeper, waker):
                task.cancel()
            for task in (sleeper, waker):
                await cancel_and_wait(task)


async def cancel_and_wait(task: asyncio.Future[Any], msg: str | None = None) -> None:
    """Cancel a task we own and wait for it, swallowing only the cancellation we caused.

    A task that already ended with an error re-raises it here.
    """
    if task.done():
        error = None if task.cancelled() else task.exception()
        if error is not None:
            raise error  # the task crashed: never hide it
        return
    task.cancel(msg)
    try:
        await task
    except asyncio.CancelledError:
        current = asyncio.current_task()
        if current is not None and current.cancelling():
            raise
