"""A recording played back as a rig: a :class:`~cdmsense.rig.port.Port` that writes the
recorded samples as protocol lines, when the timeline says, so they go through the same
decoder, link, estimator and stream as a live rig's.

It answers like firmware: HELLO with the recorded identity (capabilities dropped), ACK to
PING, RATE, ZERO, STOP and ARM, and refuses MOVE, SLIDE and HOME: a recording cannot move.
"""

from __future__ import annotations

import asyncio
import bisect
from dataclasses import dataclass

from cdmsense import protocol as p
from cdmsense.recording.timeline import Timeline
from cdmsense.rig.port import PortClosed

POLL_S = 0.05  # how often a waiting read looks at the timeline (pause, seek, speed)
MAX_BATCH = 64  # lines per read when playback runs behind


@dataclass(frozen=True, slots=True)
class TimedSample:
    log_ns: int
    sample: p.Sample


class ReplayPort:
    def __init__(self, samples: list[TimedSample], times: list[int], hello: p.Hello,
                 timeline: Timeline) -> None:
        self._samples = samples
        self._times = times
        self._hello = hello
        self._timeline = timeline
        # A fresh connection starts where the timeline is now (what played while the link
        # was down is gone, as with a live rig); a seek moves it later.
        self._generation = timeline.generation
        self._index = max(0, bisect.bisect_right(times, timeline.position_ns()) - 1)
        self._pending: list[bytes] = [p.encode(hello)]  # a board greets when opened
        self._decoder = p.LineDecoder("host")
        self._wake = asyncio.Event()
        self._closed = False

    async def read(self) -> bytes:
        while True:
            if self._closed:
                raise PortClosed("replay port closed")
            if self._pending:
                out, self._pending = b"".join(self._pending), []
                return out
            if self._generation != self._timeline.generation:
                self._generation = self._timeline.generation
                self._index = bisect.bisect_left(self._times, self._timeline.position_ns())
            if self._index < len(self._samples):
                wait = self._timeline.wall_s_until(self._times[self._index])
                if wait <= 0:
                    return self._due()
            else:
                wait = POLL_S
            self._wake.clear()
            try:
                async with asyncio.timeout(min(wait, POLL_S)):
                    await self._wake.wait()
            except TimeoutError:
                pass

    def _due(self) -> bytes:
        now = self._timeline.position_ns()
        lines: list[bytes] = []
        while (self._index < len(self._samples) and len(lines) < MAX_BATCH
               and self._times[self._index] <= now):
            lines.append(p.encode(self._samples[self._index].sample))
            self._index += 1
        return b"".join(lines)

    async def write(self, data: bytes) -> None:
        if self._closed:
            raise PortClosed("replay port closed")
        for message in self._decoder.feed(data):
            match message:
                case p.HelloRequest():
                    self._pending.append(p.encode(self._hello))
                case p.Move(ident) | p.Slide(ident) | p.Home(ident):
                    self._pending.append(p.encode(p.Ack(
                        ident, False, "replay: a recording cannot move")))
                case p.Ping(ident) | p.Rate(ident) | p.Zero(ident) | p.Stop(ident) | p.Arm(ident):
                    self._pending.append(p.encode(p.Ack(ident, True)))
                case _:
                    pass
        self._wake.set()

    async def close(self) -> None:
        self._closed = True
        self._wake.set()


class ReplayPortOpener:
    """Opens a fresh :class:`ReplayPort` on the same samples and timeline per connection."""

    def __init__(self, path: str, samples: list[TimedSample], hello: p.Hello,
                 timeline: Timeline) -> None:
        self.description = f"replay:{path}"
        self.samples = samples
        self.times = [s.log_ns for s in samples]
        self.hello = hello
        self.timeline = timeline
        self._opened = False

    async def open(self) -> ReplayPort:
        port = ReplayPort(self.samples, self.times, self.hello, self.timeline)
        if not self._opened:  # the recording starts playing when the link first opens it
            self._opened = True
            self.timeline.resume()
        return port
