"""Bounded publish/subscribe: callbacks become bounded queues, queues become async iterators.

Every subscriber gets its own queue. A full queue drops its *oldest* item, so a slow consumer
skips old data and never slows the publisher or the other subscribers.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any, Generic, TypeVar

T = TypeVar("T")


class Subscription(Generic[T]):
    """One subscriber's bounded queue; iterate it, and call :meth:`close` in ``finally``."""

    def __init__(self, owner: Broadcast[T], maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError("a subscription needs room for at least one item")
        self._owner = owner
        self._queue: asyncio.Queue[T] = asyncio.Queue(maxsize)
        self.dropped = 0
        self.closed = False

    def put(self, item: T) -> None:
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(item)

    async def get(self) -> T:
        return await self._queue.get()

    def get_nowait(self) -> T:
        return self._queue.get_nowait()

    def pending(self) -> int:
        return self._queue.qsize()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._owner.unsubscribe(self)

    def __aiter__(self) -> AsyncIterator[T]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[T]:
        while True:
            yield await self._queue.get()

    def __enter__(self) -> Subscription[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Broadcast(Generic[T]):
    """Fan one stream of items out to any number of bounded subscriptions."""

    def __init__(self) -> None:
        self._subscribers: list[Subscription[T]] = []

    def subscribe(self, maxsize: int = 256) -> Subscription[T]:
        sub = Subscription(self, maxsize)
        self._subscribers.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription[T]) -> None:
        if sub in self._subscribers:
            self._subscribers.remove(sub)

    def publish(self, item: T) -> None:
        for sub in self._subscribers:
            sub.put(item)

    @property
    def subscriber_count(self) -> int:
        return len(self._subscribers)


class Hub:
    """The daemon's event hub: topic + JSON payload, fanned out to ``/ws/events`` clients."""

    def __init__(self) -> None:
        self._broadcast: Broadcast[dict[str, Any]] = Broadcast()

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        self._broadcast.publish({"topic": topic, **payload})

    def subscribe(self, maxsize: int = 256) -> Subscription[dict[str, Any]]:
        return self._broadcast.subscribe(maxsize)

    @property
    def subscriber_count(self) -> int:
        return self._broadcast.subscriber_count
