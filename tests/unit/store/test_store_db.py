"""The SQLite store: migrations, WAL, rows keyed by index, recovery at start-up."""

from __future__ import annotations

import math
import sqlite3
import time
from dataclasses import replace
from pathlib import Path

import pytest

from cdmsense.store import DB_FILENAME, SCHEMA_VERSION, DuplicateRow, Store, StoreError
from cdmsense.store.schema import MIGRATIONS, migrate, schema_version
from unit.store.row_factory import make_row


def new_trial(store: Store, total: int = 3) -> int:
    return store.create_trial({"section": 1}, section=1, direction="positive", label="t",
                              total_rows=total).id


def test_fresh_database_is_wal_at_the_latest_schema(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    try:
        assert store.schema_version == SCHEMA_VERSION == len(MIGRATIONS)
        conn = sqlite3.connect(tmp_path / DB_FILENAME)
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        assert {"trials", "rows", "campaigns", "calibrations", "models"} <= tables
        conn.close()
    finally:
        store.close()


def test_an_older_schema_is_migrated_with_its_data(tmp_path: Path) -> None:
    path = tmp_path / DB_FILENAME
    conn = sqlite3.connect(path, isolation_level=None)
    assert migrate(conn, target=1) == 1
    conn.execute("INSERT INTO trials (state, section, direction, total_rows, spec_json, "
                 "created_at) VALUES ('completed', 2, 'both', 578, '{}', 0)")
    conn.close()
    store = Store(path)
    try:
        assert store.schema_version == SCHEMA_VERSION
        trial = store.trial(1)
        assert trial is not None and trial.section == 2 and trial.total_rows == 578
        store.save_calibration("camera", {"rms_px": 0.13})
        assert store.latest_calibration("camera") == {"rms_px": 0.13}
    finally:
        store.close()


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / DB_FILENAME
    conn = sqlite3.connect(path)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(StoreError, match="newer"):
        Store(path)


def test_migrations_are_idempotent(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / "x.db", isolation_level=None)
    migrate(conn)
    migrate(conn)
    assert schema_version(conn) == SCHEMA_VERSION


def test_rows_round_trip_and_are_keyed_by_index(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    try:
        tid = new_trial(store)
        store.insert_row(make_row(tid, 0))
        store.insert_row(make_row(tid, 1, truth=False))
        with pytest.raises(DuplicateRow):
            store.insert_row(make_row(tid, 1))
        rows = store.rows(tid)
        assert [r.index for r in rows] == [0, 1]
        assert math.isnan(rows[0].r_r_sd)  # NaN is stored as NULL and comes back as NaN
        assert replace(rows[0], r_r_sd=0.0) == replace(make_row(tid, 0), r_r_sd=0.0)
        assert rows[0].joints_mm == make_row(tid, 0).joints_mm
        assert rows[1].joints_mm is None and rows[1].flags == ("no_camera",)
        assert store.next_index(tid) == 2 and store.row_count(tid) == 2
        record = store.trial(tid)
        assert record is not None and record.done_rows == 2
    finally:
        store.close()


def test_unfinished_trials_become_interrupted_at_start_up_with_rows_intact(
        tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    running, paused, queued, done = (new_trial(store) for _ in range(4))
    store.set_trial_state(running, "running", started=True)
    store.set_trial_state(paused, "paused", "paused by request")
    store.set_trial_state(done, "completed", "all rows", ended=True)
    for i in range(2):
        store.insert_row(make_row(running, i))
    campaign = store.create_campaign({}, label="c")
    store.set_campaign_state(campaign.id, "running")
    store.close()

    store = Store.open(tmp_path)
    try:
        assert store.interrupted_at_open == [running, paused, queued]
        for tid in (running, paused, queued):
            record = store.trial(tid)
            assert record is not None and record.state == "interrupted" and record.reason
        assert store.trial(done).state == "completed"  # type: ignore[union-attr]
        assert [r.index for r in store.rows(running)] == [0, 1]
        assert store.campaign(campaign.id).state == "interrupted"  # type: ignore[union-attr]
        assert store.integrity_check() == "ok"
    finally:
        store.close()


def test_a_row_commit_is_cheap(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    try:
        tid = new_trial(store, total=500)
        t0 = time.perf_counter()
        for i in range(500):
            store.insert_row(make_row(tid, i))
        per_row_ms = (time.perf_counter() - t0) / 500 * 1e3
        assert per_row_ms < 5.0, f"{per_row_ms:.2f} ms per committed row"
    finally:
        store.close()


def test_models_and_reader_connection(tmp_path: Path) -> None:
    store = Store.open(tmp_path)
    try:
        store.register_model("m1", "/x.onnx", {"r2": 0.99})
        assert store.activate_model("m1") and not store.activate_model("nope")
        assert store.models()[0]["active"] is True
        tid = new_trial(store)
        store.insert_row(make_row(tid, 0))
        reader = store.reader()
        with pytest.raises(sqlite3.OperationalError):
            reader.execute("DELETE FROM rows")
        reader.close()
    finally:
        store.close()

