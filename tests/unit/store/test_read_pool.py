"""The store's read pool: bounded, one snapshot per job, read-only, closed with the store."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import pytest

from cdmsense.store import Store, StoreError
from cdmsense.store.db import select_trials
from cdmsense.store.errors import StoreBusy, StoreWriteError
from cdmsense.store.read_pool import READ_THREADS, READS_WAITING


def _trial(store: Store) -> int:
    return store.create_trial({}, section=1, direction="positive", label="t",
                              total_rows=289).id


async def test_a_job_sees_one_snapshot_while_the_writer_commits(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    try:
        _trial(store)
        first_read = threading.Event()
        written = threading.Event()

        def job(conn: object) -> tuple[int, int]:
            before = len(select_trials(conn))  # type: ignore[arg-type]
            first_read.set()
            assert written.wait(10)
            return before, len(select_trials(conn))  # type: ignore[arg-type]

        reading = asyncio.create_task(store.reads.run(job))
        assert await asyncio.to_thread(first_read.wait, 10)
        _trial(store)  # the writer goes on beside the reader (WAL)
        written.set()
        assert await reading == (1, 1)  # not half of the store's history
        assert await store.reads.run(lambda conn: len(select_trials(conn))) == 2
    finally:
        store.close()


async def test_reads_beyond_the_bound_are_refused_not_queued(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    release = threading.Event()
    try:
        def held(conn: object) -> int:
            assert release.wait(10)
            return 1

        limit = READ_THREADS + READS_WAITING
        under_way = [asyncio.ensure_future(store.reads.run(held)) for _ in range(limit)]
        await asyncio.sleep(0)
        assert store.reads.pending == limit
        with pytest.raises(StoreBusy):
            await store.reads.run(held)
        release.set()
        assert await asyncio.gather(*under_way) == [1] * limit
        assert store.reads.pending == 0
        assert await store.reads.run(held) == 1  # room again
    finally:
        release.set()
        store.close()


async def test_the_connections_are_read_only_and_errors_are_the_stores(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    try:
        with pytest.raises(StoreWriteError, match="read"):
            await store.reads.run(lambda conn: conn.execute("DELETE FROM trials"))
        with pytest.raises(StoreWriteError):
            await store.reads.run(lambda conn: conn.execute("SELECT nothing FROM nowhere"))
        assert await store.reads.run(lambda conn: 7) == 7  # the pool goes on
    finally:
        store.close()


async def test_close_waits_for_the_read_under_way_then_refuses(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    started = threading.Event()
    release = threading.Event()

    def slow(conn: object) -> str:
        started.set()
        assert release.wait(10)
        return "done"

    reading = asyncio.ensure_future(store.reads.run(slow))
    assert await asyncio.to_thread(started.wait, 10)
    threading.Timer(0.05, release.set).start()
    await asyncio.to_thread(store.close)
    assert await reading == "done"
    with pytest.raises(StoreError, match="closed"):
        await store.reads.run(lambda conn: 1)


async def test_a_data_directory_with_uri_characters_in_its_name(tmp_path: Path) -> None:
    store = Store.open(tmp_path / "runs #3 ?50% done")
    try:
        _trial(store)
        assert await store.reads.run(lambda conn: len(select_trials(conn))) == 1
    finally:
        store.close()
