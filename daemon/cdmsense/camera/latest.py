"""A one-slot, thread-safe holder: the newest value wins, nothing queues up."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestValue(Generic[T]):
    """``put`` replaces the value (a drop if nobody took it); readers get the newest.

    Subscribers are called after every ``put`` from the putting thread; an asyncio consumer
    subscribes with ``loop.call_soon_threadsafe(event.set)``.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self._seq = 0
        self._taken_seq = 0
        self._dropped = 0
        self._subscribers: list[Callable[[], None]] = []

    @property
    def dropped(self) -> int:
        """Values replaced before anyone took them."""
        return self._dropped

    @property
    def seq(self) -> int:
        return self._seq

    def put(self, value: T) -> int:
        with self._cond:
            if self._seq > self._taken_seq:
                self._dropped += 1
            self._value = value
            self._seq += 1
            seq = self._seq
            self._cond.notify_all()
            subscribers = list(self._subscribers)
        for notify in subscribers:
            notify()
        return seq

    def peek(self) -> tuple[int, T] | None:
        """The newest value and its sequence number, without taking it."""
        with self._cond:
            return None if self._value is None else (self._seq, self._value)

    def take(self) -> tuple[int, T] | None:
        """The newest value, marked as taken (so replacing it next is not a drop)."""
        with self._cond:
            if self._value is None:
                return None
            self._taken_seq = self._seq
            return self._seq, self._value

    def wait_newer(self, seq: int, timeout_s: float) -> tuple[int, T] | None:
        """Block until a value newer than ``seq`` is there (and take it), or ``None`` on timeout."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._seq > seq, timeout_s):
                return None
            assert self._value is not None
            self._taken_seq = self._seq
            return self._seq, self._value

    def subscribe(self, notify: Callable[[], None]) -> Callable[[], None]:
        """Call ``notify`` after each put; returns the unsubscribe function."""
        with self._cond:
            self._subscribers.append(notify)

        def unsubscribe() -> None:
            with self._cond:
                if notify in self._subscribers:
                    self._subscribers.remove(notify)

        return unsubscribe
