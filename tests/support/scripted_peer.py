"""The device side of a pty whose every byte the test decides (a "rig" that says what the test
needs it to say), and a link timing fast enough for such tests."""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty

from cdmsense import protocol as p
from cdmsense.rig.link import LinkTiming

FAST = LinkTiming(hello_timeout_s=2.0, hello_retry_s=0.2, ack_timeout_s=0.5,
                  ping_interval_s=0.2, stale_after_s=2.0, backoff_initial_s=0.05,
                  backoff_max_s=0.2)


class ScriptedPeer:
    """The device side of a pty: the test decides every byte the "rig" sends."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.decoder = p.LineDecoder("host")
        self.received: asyncio.Queue[p.HostMessage] = asyncio.Queue()
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except OSError:
            return
        for item in self.decoder.feed(data):
            if not isinstance(item, p.LineError):
                self.received.put_nowait(item)  # type: ignore[arg-type]

    def send(self, data: bytes) -> None:
        os.write(self.master, data)

    async def expect(self, kind: type, timeout_s: float = 2.0) -> p.HostMessage:
        async with asyncio.timeout(timeout_s):
            while True:
                message = await self.received.get()
                if isinstance(message, kind):
                    return message

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)
