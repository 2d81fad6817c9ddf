"""Reads off the event loop: a small pool of read-only SQLite connections in worker threads.

The store's own connection (the writer, and the short reads the trial runner makes) stays on
the loop. A read that turns many rows into Python objects (the trial list with a 1000-trial
queue, a 10 000-row page) holds the loop for tens to hundreds of milliseconds there; here it
runs in one of :data:`READ_THREADS` threads, each with a read-only connection of its own, and the
loop only waits for the GIL (Python's switch interval, 5 ms) while it runs.

* **Consistent**: each job runs in one read transaction (``BEGIN`` ... ``COMMIT``): in WAL mode
  every statement of the job sees the same committed snapshot, never half of a write.
* **Bounded**: at most :data:`READ_THREADS` jobs run and :data:`READS_WAITING` more wait; one
  beyond that is refused with :class:`StoreBusy` at once (the API answers 503), so no queue of
  reads grows without end.
* **Closed**: :meth:`ReadPool.close` waits for the jobs under way, drops the waiting ones and
  closes every connection.
"""

from __future__ import annotations

import asyncio
import queue
import sqlite3
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Concatenate, ParamSpec, TypeVar

from cdmsense.store.errors import StoreBusy, StoreError, StoreWriteError

READ_THREADS = 2
"""Worker threads, each with its own read-only connection (SQLite reads them concurrently)."""
READS_WAITING = 32
"""Jobs that may wait for a thread; beyond, :class:`StoreBusy`."""

P = ParamSpec("P")
T = TypeVar("T")
Opener = Callable[[], sqlite3.Connection]


class ReadPool:
    """Read-only connections to one database, each used by one worker thread at a time.

    ``open_connection`` makes a read-only connection (called in a worker thread, lazily: a pool
    nobody reads from opens nothing and starts no thread)."""

    def __init__(self, open_connection: Opener, *, name: Path | str,
                 threads: int = READ_THREADS, waiting: int = READS_WAITING) -> None:
        self._open = open_connection
        self._name = str(name)
        self._limit = threads + waiting
        self._executor = ThreadPoolExecutor(max_workers=threads,
                                            thread_name_prefix="store-read")
        self._idle: queue.SimpleQueue[sqlite3.Connection] = queue.SimpleQueue()
        self._opened: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._pending = 0
        self._closed = False

    @property
    def pending(self) -> int:
        """Jobs running or waiting now."""
        return self._pending

    async def run(self, job: Callable[Concatenate[sqlite3.Connection, P], T],
                  *args: P.args, **kwargs: P.kwargs) -> T:
        """``job(connection, *args, **kwargs)`` in a worker thread, in one read transaction;
        its result. sqlite3's errors come out as the store's; :class:`StoreBusy` when
        :data:`READ_THREADS` + :data:`READS_WAITING` jobs are already under way.

        Cancelling the caller drops a job that has not started; one that has finishes (its
        result unused) and keeps its place in the bound until then."""
        future = self.submit(job, *args, **kwargs)
        return await asyncio.wrap_future(future)

    def submit(self, job: Callable[Concatenate[sqlite3.Connection, P], T],
               *args: P.args, **kwargs: P.kwargs) -> Future[T]:
        """:meth:`run` for any thread: the job's :class:`~concurrent.futures.Future`."""
        with self._lock:
            if self._closed:
                raise StoreError(f"{self._name}: the store is closed")
            if self._pending >= self._limit:
                raise StoreBusy(f"{self._name}: {self._pending} reads are under way or "
                                "waiting; try again in a moment")
            self._pending += 1

            def call(conn: sqlite3.Connection) -> T:
                return job(conn, *args, **kwargs)

            try:
                future = self._executor.submit(self._in_transaction, call)
            except RuntimeError as exc:  # the executor shut down under us
                self._pending -= 1
                raise StoreError(f"{self._name}: the store is closed") from exc
        # Done when the job ends, or when it is cancelled before it starts: either way it
        # leaves the bound.
        future.add_done_callback(self._release)
        return future

    def _release(self, _: Future[T]) -> None:
        with self._lock:
            self._pending -= 1

    def _in_transaction(self, call: Callable[[sqlite3.Connection], T]) -> T:
        conn = self._connection()
        try:
            try:
                conn.execute("BEGIN")  # deferred: the snapshot is taken at the first read
                try:
                    return call(conn)
                finally:
                    if conn.in_transaction:
                        conn.execute("COMMIT")  # a read transaction: nothing to write
            except sqlite3.Error as exc:
                raise StoreWriteError(
                    f"{self._name}: read: {exc} ({exc.sqlite_errorname})") from exc
        finally:
            self._idle.put(conn)

    def _connection(self) -> sqlite3.Connection:
        try:
            return self._idle.get_nowait()
        except queue.Empty:
            pass
        # At most one connection per thread: a thread only opens one when none is idle.
        try:
            conn = self._open()
        except sqlite3.Error as exc:
            raise StoreWriteError(f"{self._name}: cannot open a read connection: {exc}"
                                  ) from exc
        with self._lock:
            self._opened.append(conn)
        return conn

    def close(self) -> None:
        """Wait for the jobs under way, drop the waiting ones, close every connection. Once
        closed, :meth:`run` refuses (:class:`StoreError`)."""
        with self._lock:
            self._closed = True
        self._executor.shutdown(wait=True, cancel_futures=True)
        with self._lock:
            opened, self._opened = self._opened, []
        for conn in opened:
            conn.close()
