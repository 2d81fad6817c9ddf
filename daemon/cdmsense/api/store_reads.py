"""Answers read off the event loop: a store read, its views and their JSON, in a worker thread.

A route hands :func:`read_json` a job of :mod:`cdmsense.trials.reads` (a function of a read
connection); the job runs on the store's read pool (:attr:`cdmsense.store.Store.reads`), and
its result is encoded there too, with the TypeAdapter of the route's answer type, as FastAPI
would encode it on the loop (``dump_json(by_alias=True)``): the same bytes, built where they
do not hold the loop. The route declares ``response_model`` for its schema and returns the
:class:`~fastapi.responses.Response` this gives.
"""

from __future__ import annotations

import functools
import sqlite3
from collections.abc import Callable
from typing import Any, Concatenate, ParamSpec, TypeVar

from fastapi.responses import Response
from pydantic import TypeAdapter

from cdmsense.service import Services
from cdmsense.trials.reads import read_rows_chunks
from cdmsense.trials.views import RowPayload, RowsPage

P = ParamSpec("P")
T = TypeVar("T")


@functools.cache
def _adapter(answer_type: Any) -> TypeAdapter[Any]:
    return TypeAdapter(answer_type)


async def read_json(services: Services, answer_type: Any,
                    job: Callable[Concatenate[sqlite3.Connection, P], T],
                    *args: P.args, **kwargs: P.kwargs) -> Response:
    """``job``'s result as ``answer_type`` JSON, read and encoded in the store's read pool.

    The job's own exceptions (an unknown id) come out here for the route to answer."""
    def encoded(conn: sqlite3.Connection) -> bytes:
        # The adapter too is made in the worker (its first use builds a schema: milliseconds).
        return _adapter(answer_type).dump_json(job(conn, *args, **kwargs), by_alias=True)

    return Response(content=await services.store.reads.run(encoded),
                    media_type="application/json")


def rows_page_json(conn: sqlite3.Connection, trial_id: int, *, offset: int, limit: int,
                   chunk: int = 500) -> bytes:
    """``GET /api/trials/{id}/rows``'s JSON, the bytes :class:`RowsPage` encodes to, built
    ``chunk`` rows at a time: a 10 000-row page never lives whole as Python objects, so the
    garbage collections its build sets off stay short (each one holds the GIL: the loop's
    lag). ``rows`` is the page's last field: each chunk's list is spliced into it."""
    head, chunks = read_rows_chunks(conn, trial_id, offset=offset, limit=limit, chunk=chunk)
    start = _adapter(RowsPage).dump_json(head, by_alias=True)
    assert start.endswith(b"[]}"), start  # the rows, empty, last
    rows = _adapter(list[RowPayload])
    parts = [rows.dump_json(c, by_alias=True)[1:-1] for c in chunks]
    return b"".join((start[:-2], b",".join(parts), b"]}"))


async def read_rows_json(services: Services, trial_id: int, *, offset: int,
                         limit: int) -> Response:
    """:func:`rows_page_json` in the store's read pool, as the route's answer."""
    body = await services.store.reads.run(rows_page_json, trial_id, offset=offset,
                                          limit=limit)
    return Response(content=body, media_type="application/json")
