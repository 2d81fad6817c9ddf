"""The coroutine that runs a :class:`TwinFirmware` against a byte transport, on the twin's clock.

A transport hands host bytes to :meth:`FirmwareDriver.feed` (from a reader callback or a port's
``write``) and gives :meth:`FirmwareDriver.run` a sink for the firmware's output. The driver
sleeps on the :class:`~cdmsense.clock.Clock` until the firmware's next deadline or until input
arrives, whichever is first, so a sped-up clock runs the whole twin sped up.

With ``step_in_thread`` each step (the firmware acting on the bytes that arrived, then running
its world up to the clock's now) runs in one worker thread of the driver's own, one step at a
time, and its output goes to the sink back on the loop: a twin with external loads solves them
at every substep of a motion (``sim/cdm.py``), tens of milliseconds a step, which must not hold
the daemon's event loop. The steps are the same calls in the same order either way, so the twin
says the same things; only the loop is free meanwhile.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from cdmsense.clock import Clock
from cdmsense.sim.firmware import ResetCause, TwinFirmware

Sink = Callable[[bytes], None]

# Like the Arduino's serial receive buffer (much larger, but finite): more is dropped.
RX_BUFFER_BYTES = 4096


class FirmwareDriver:
    """Owns the firmware's schedule; one :meth:`run` at a time."""

    def __init__(self, firmware: TwinFirmware, clock: Clock,
                 rx_buffer_bytes: int = RX_BUFFER_BYTES, *, step_in_thread: bool = False) -> None:
        self.firmware = firmware
        self.clock = clock
        self.step_in_thread = step_in_thread
        self._inbox = bytearray()
        self._rx_limit = rx_buffer_bytes
        self._wake = asyncio.Event()
        # Held by each step, and by whoever else touches the firmware from the loop (a reset):
        # with ``step_in_thread`` a step may be under way in the worker meanwhile.
        self._firmware_lock = threading.Lock()
        self._boots = 0  # reboots so far: bytes taken in before one are lost with it
        self.rx_dropped_bytes = 0

    def feed(self, data: bytes) -> None:
        """Host bytes arrived; bytes beyond the receive buffer are dropped (and counted)."""
        room = self._rx_limit - len(self._inbox)
        if len(data) > room:
            self.rx_dropped_bytes += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        self._inbox += data
        self._wake.set()

    def reset_firmware(self, cause: ResetCause = "ext") -> None:
        """Reboot the firmware for ``cause`` (between steps: it waits for one under way in
        the worker). Host bytes it had not read yet are lost with the reboot, as a board's
        receive buffer is (and its bootloader eats what arrives while it waits): a MOVE sent
        just before a reset never runs after it."""
        with self._firmware_lock:
            self.firmware.reset(cause)
            self._inbox.clear()
            self._boots += 1

    async def run(self, sink: Sink) -> None:
        """Run the firmware forever, sending its output to ``sink``; stops on cancellation."""
        executor = (ThreadPoolExecutor(1, thread_name_prefix="twin-firmware")
                    if self.step_in_thread else None)
        loop = asyncio.get_running_loop()
        try:
            while True:
                data, boot = bytes(self._inbox), self._boots
                self._inbox.clear()
                if executor is None:
                    out = self._step(data, boot)
                else:
                    out = await loop.run_in_executor(executor, self._step, data, boot)
                if out:
                    sink(out)
                delay = self.firmware.next_deadline() - self.clock.now()
                if delay > 0 and not self._inbox:
                    await self._wait(delay)
                else:  # behind schedule (a fast clock): still let the rest of the loop run
                    await asyncio.sleep(0)
        finally:
            if executor is not None:
                # A step still under way finishes first (milliseconds): nothing touches the
                # twin from the worker once run has returned.
                executor.shutdown(wait=True, cancel_futures=True)

    def _step(self, data: bytes, boot: int) -> bytes:
        """The firmware acts on ``data`` (unless it rebooted since they came: lost), then runs
        up to the clock's now; its output."""
        with self._firmware_lock:
            if data and boot == self._boots:
                self.firmware.receive(data)
            return self.firmware.poll()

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
