"""``GET /api/trials/{id}/rows`` is encoded in chunks off the loop: the same bytes as the whole
page encoded at once, as FastAPI encodes a route's answer (``dump_json(by_alias=True)``)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pytest
from pydantic import TypeAdapter

from cdmsense.api.store_reads import rows_page_json
from cdmsense.store import Store
from cdmsense.trials.reads import read_rows_page
from cdmsense.trials.views import RowsPage
from support.rows import make_row


@pytest.mark.parametrize("chunk", [1, 3, 500])
@pytest.mark.parametrize(("offset", "limit"), [(0, 10_000), (2, 4), (7, 5), (50, 10)])
def test_chunked_rows_page_is_the_whole_page(tmp_path: Path, chunk: int, offset: int,
                                             limit: int) -> None:
    store = Store.open(tmp_path)
    try:
        trial = store.create_trial({}, section=1, direction="positive", label="t",
                                   total_rows=289)
        for i in range(10):  # truth on some, none (NaN and nulls) on the others
            store.insert_row(make_row(trial.id, i, truth=i % 3 != 0))
        with contextlib.closing(store.reader()) as conn:
            whole = TypeAdapter(RowsPage).dump_json(
                read_rows_page(conn, trial.id, offset=offset, limit=limit), by_alias=True)
            chunked = rows_page_json(conn, trial.id, offset=offset, limit=limit, chunk=chunk)
        assert chunked == whole
        page = json.loads(chunked)
        assert page["total"] == 10 and len(page["rows"]) == max(0, min(limit, 10 - offset))
    finally:
        store.close()
