"""The store: one SQLite database in WAL mode in the data directory.

Calls are synchronous and cheap (a row insert is one small transaction, well under a millisecond
to a few milliseconds with ``synchronous=NORMAL``; see ``bench/trials.py``), so the trial runner
makes them on the event loop. Reads that turn many rows into objects (the API's lists, a rows
page) go through :attr:`Store.reads`, a small pool of read-only connections in worker threads
(``read_pool.py``); the longest (exports, archives) open their own connection with
:meth:`Store.reader` in a thread. WAL lets both proceed beside the writer.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any
from urllib.parse import quote

from cdmsense.store.errors import DuplicateRow, StoreError, StoreFull, StoreWriteError
from cdmsense.store.read_pool import ReadPool
from cdmsense.store.records import (
    JOINTS,
    CampaignRecord,
    EventRecord,
    TrialDraft,
    TrialRecord,
    TrialRow,
)
from cdmsense.store.schema import migrate

DB_FILENAME = "cdmsense.sqlite3"
# A ballast file beside the database, given up when a write finds the disk full, so that the
# end of the trial that hit it (a few small UPDATEs) can still be recorded. It is made again
# before each trial starts (:meth:`Store.ensure_reserve`), so a second full disk in one run
# finds it too.
RESERVE_FILENAME = "cdmsense.reserve"
RESERVE_BYTES = 512 * 1024

# States the store must know about to keep its promise at start-up; the state machine itself
# lives in cdmsense.trials.
log = logging.getLogger(__name__)

_LIVE_STATES = ("queued", "running", "paused")
INTERRUPTED = "interrupted"

_ROW_COLUMNS = (
    "trial_id, idx, phase, direction, commanded_steps, t_s, wall_time_s, "
    "e_l_mm, e_r_mm, r_l, r_r, x1, y1, x2, y2, x3, y3, x4, y4, x5, y5, "
    "n_samples, e_l_sd_mm, e_r_sd_mm, r_l_sd, r_r_sd, n_frames, "
    "j1_sd_mm, j2_sd_mm, j3_sd_mm, j4_sd_mm, j5_sd_mm, flags"
)
_ROW_INSERT = (f"INSERT INTO rows ({_ROW_COLUMNS}) VALUES "
               f"({', '.join(':' + c.strip() for c in _ROW_COLUMNS.split(','))})")

_TRIAL_SELECT = (
    "SELECT t.id, t.state, t.reason, t.spec_json, t.section, t.direction, t.label, "
    "t.total_rows, (SELECT COUNT(*) FROM rows r WHERE r.trial_id = t.id) AS done_rows, "
    "t.created_at, "
    "t.started_at, t.ended_at, t.campaign_id, t.campaign_pos, t.rig_json, t.notes, t.tags_json "
    "FROM trials t"
)
_CAMPAIGN_SELECT = (
    "SELECT id, state, reason, spec_json, label, created_at, started_at, ended_at, "
    "identity_json, notes, tags_json FROM campaigns"
)
_EVENT_SELECT = "SELECT id, trial_id, campaign_id, t, kind, detail FROM events"
# The event kinds the store writes itself; others (a prompt, say) come through add_event.
EVENT_CREATED = "created"
EVENT_STATE = "state"
EVENT_ANNOTATED = "annotated"


def _db(value: float) -> float | None:
    """NaN is how records say "no value"; SQLite says NULL."""
    return None if math.isnan(value) else value


def _py(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _row_params(row: TrialRow) -> dict[str, object]:
    """The row's columns by name (``_ROW_INSERT`` names its parameters)."""
    values: dict[str, object] = {
        "trial_id": row.trial_id, "idx": row.index, "phase": row.phase,
        "direction": row.direction, "commanded_steps": row.commanded_steps, "t_s": row.t_s,
        "wall_time_s": _db(row.wall_time_s), "e_l_mm": _db(row.e_l_mm),
        "e_r_mm": _db(row.e_r_mm), "r_l": _db(row.r_l), "r_r": _db(row.r_r),
        "n_samples": row.n_samples, "e_l_sd_mm": _db(row.e_l_sd_mm),
        "e_r_sd_mm": _db(row.e_r_sd_mm), "r_l_sd": _db(row.r_l_sd), "r_r_sd": _db(row.r_r_sd),
        "n_frames": row.n_frames, "flags": "|".join(row.flags),
    }
    for n in range(1, JOINTS + 1):
        xy = None if row.joints_mm is None else row.joints_mm[n - 1]
        values[f"x{n}"] = None if xy is None else _db(xy[0])
        values[f"y{n}"] = None if xy is None else _db(xy[1])
        values[f"j{n}_sd_mm"] = None if row.joint_sd_mm is None else _db(row.joint_sd_mm[n - 1])
    return values


def _row_from(r: sqlite3.Row) -> TrialRow:
    joints: tuple[tuple[float, float], ...] | None = None
    if any(r[f"{axis}{n}"] is not None for n in range(1, JOINTS + 1) for axis in "xy"):
        joints = tuple((_py(r[f"x{n}"]), _py(r[f"y{n}"])) for n in range(1, JOINTS + 1))
    spreads = [r[f"j{n}_sd_mm"] for n in range(1, JOINTS + 1)]
    return TrialRow(
        trial_id=int(r["trial_id"]), index=int(r["idx"]), phase=r["phase"],
        direction=r["direction"], commanded_steps=int(r["commanded_steps"]),
        t_s=float(r["t_s"]), wall_time_s=_py(r["wall_time_s"]), e_l_mm=_py(r["e_l_mm"]),
        e_r_mm=_py(r["e_r_mm"]), r_l=_py(r["r_l"]), r_r=_py(r["r_r"]), joints_mm=joints,
        n_samples=int(r["n_samples"]), e_l_sd_mm=_py(r["e_l_sd_mm"]),
        e_r_sd_mm=_py(r["e_r_sd_mm"]), r_l_sd=_py(r["r_l_sd"]), r_r_sd=_py(r["r_r_sd"]),
        n_frames=int(r["n_frames"]),
        joint_sd_mm=None if all(v is None for v in spreads) else tuple(map(_py, spreads)),
        flags=tuple(f for f in str(r["flags"]).split("|") if f),
    )


def _json_or_none(text: str | None) -> dict[str, Any] | None:
    if text is None:
        return None
    value = json.loads(text)
    return value if isinstance(value, dict) else None


def _tags(text: str | None) -> tuple[str, ...]:
    value = json.loads(text or "[]")
    return tuple(str(v) for v in value) if isinstance(value, list) else ()


def _state_detail(state: str, reason: str) -> str:
    return f"{state}: {reason}" if reason else state


def _trial_from(r: sqlite3.Row) -> TrialRecord:
    return TrialRecord(
        id=int(r["id"]), state=r["state"], reason=r["reason"], spec=json.loads(r["spec_json"]),
        section=int(r["section"]), direction=r["direction"], label=r["label"],
        total_rows=int(r["total_rows"]), done_rows=int(r["done_rows"]),
        created_at=float(r["created_at"]), started_at=r["started_at"], ended_at=r["ended_at"],
        campaign_id=r["campaign_id"], campaign_pos=r["campaign_pos"],
        rig=_json_or_none(r["rig_json"]), notes=r["notes"], tags=_tags(r["tags_json"]),
    )


def _campaign_from(r: sqlite3.Row) -> CampaignRecord:
    return CampaignRecord(
        id=int(r["id"]), state=r["state"], reason=r["reason"], spec=json.loads(r["spec_json"]),
        label=r["label"], created_at=float(r["created_at"]), started_at=r["started_at"],
        ended_at=r["ended_at"], identity=_json_or_none(r["identity_json"]),
        notes=r["notes"], tags=_tags(r["tags_json"]),
    )


def _event_from(r: sqlite3.Row) -> EventRecord:
    return EventRecord(id=int(r["id"]), t=float(r["t"]), kind=r["kind"], detail=r["detail"],
                       trial_id=r["trial_id"], campaign_id=r["campaign_id"])


def is_disk_full(exc: sqlite3.Error) -> bool:
    """SQLite's ``SQLITE_FULL`` ("database or disk is full"), by its result code."""
    return exc.sqlite_errorcode & 0xFF == sqlite3.SQLITE_FULL


def store_error(exc: sqlite3.Error, what: str) -> StoreWriteError:
    """sqlite3's error as the store's: :class:`StoreFull` for a full disk."""
    kind = StoreFull if is_disk_full(exc) else StoreWriteError
    return kind(f"{what}: {exc} ({exc.sqlite_errorname})")


@contextmanager
def _translated(what: str) -> Iterator[None]:
    try:
        yield
    except sqlite3.Error as exc:
        raise store_error(exc, what) from exc


def connect(path: Path, *, readonly: bool = False) -> sqlite3.Connection:
    """A connection with the pragmas every CDMSense connection uses."""
    if readonly:
        # The path quoted: a '?', '#' or '%' in the data directory's name is part of the name.
        conn = sqlite3.connect(f"file:{quote(str(path.absolute()))}?mode=ro", uri=True,
                               isolation_level=None, check_same_thread=False)
        conn.execute("PRAGMA query_only = ON")
    else:
        conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    conn.row_factory = sqlite3.Row  # columns read by name
    conn.execute("PRAGMA busy_timeout = 5000")
    conn.execute("PRAGMA foreign_keys = ON")
    if not readonly:
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            conn.close()
            raise StoreError(f"{path}: cannot switch the database to WAL mode (got {mode})")
        conn.execute("PRAGMA synchronous = NORMAL")
    return conn


class Store:
    """Trials, rows, campaigns and calibrations in ``<data_dir>/cdmsense.sqlite3``.

    Open it once per daemon (:meth:`open`), which applies migrations and marks every trial and
    campaign the previous process left unfinished as ``interrupted``; :attr:`interrupted_at_open`
    says which.
    """

    def __init__(self, path: Path, *, max_db_bytes: int | None = None) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._conn = connect(path)
        if max_db_bytes is not None:  # SQLite answers SQLITE_FULL past it, as a full disk
            page = int(self._conn.execute("PRAGMA page_size").fetchone()[0])
            self._conn.execute(f"PRAGMA max_page_count = {max(1, max_db_bytes // page)}")
        self._lock = threading.Lock()
        try:
            self.schema_version = migrate(self._conn)
        except BaseException:
            self._conn.close()
            raise
        self.interrupted_at_open: list[int] = []
        # Reads off the event loop (its threads and connections start at the first read).
        self.reads = ReadPool(self.reader, name=path)
        self._reserve = path.with_name(RESERVE_FILENAME)
        self.ensure_reserve()

    def ensure_reserve(self) -> bool:
        """Make the reserve file if it is missing (given up on a full disk); ``False`` when
        there is no room for it yet. Cheap when it is there (one ``stat``)."""
        with suppress(OSError):
            if self._reserve.stat().st_size >= RESERVE_BYTES:
                return True
        try:
            with self._reserve.open("wb") as f:
                f.write(b"\0" * RESERVE_BYTES)
                f.flush()
                os.fsync(f.fileno())  # blocks really taken, not just promised by the cache
        except OSError:
            with suppress(OSError):
                self._reserve.unlink()
            return False
        return True

    def _release_reserve(self, why: BaseException) -> None:
        try:
            self._reserve.unlink()
        except OSError:
            return  # already given up (or never made): nothing more to free
        log.error("store %s: %s; gave up the %d kB reserve so the trial's end can be recorded",
                  self.path, why, RESERVE_BYTES // 1024)

    @classmethod
    def open(cls, data_dir: Path, *, max_db_bytes: int | None = None) -> Store:
        """Open (creating if need be) the store in ``data_dir`` and recover from a crash.

        ``max_db_bytes`` caps the database's size (the daemon sets none): writes past it fail
        with :class:`StoreFull`, as on a full disk."""
        store = cls(data_dir / DB_FILENAME, max_db_bytes=max_db_bytes)
        store.interrupted_at_open = store.mark_unfinished_interrupted(
            "the daemon stopped while the trial was unfinished")
        return store

    def close(self) -> None:
        """Close the read pool (its reads under way finish first), then the writer."""
        self.reads.close()
        with self._lock:
            self._conn.close()

    def reader(self) -> sqlite3.Connection:
        """A fresh read-only connection for long reads in another thread; close it after."""
        return connect(self.path, readonly=True)

    @contextmanager
    def _tx(self, what: str = "write") -> Iterator[sqlite3.Connection]:
        """One write transaction; sqlite3's errors come out as the store's own."""
        with self._lock:
            try:
                self._conn.execute("BEGIN IMMEDIATE")
                try:
                    yield self._conn
                    self._conn.execute("COMMIT")
                except BaseException:
                    # A COMMIT that fails (disk full, I/O error) leaves the transaction open:
                    # roll it back, or every later BEGIN fails and the store is wedged for good.
                    if self._conn.in_transaction:
                        with suppress(sqlite3.Error):
                            self._conn.execute("ROLLBACK")
                    raise
            except sqlite3.Error as exc:
                if is_disk_full(exc):
                    self._release_reserve(exc)
                raise store_error(exc, f"{self.path}: {what}") from exc

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        with self._lock, _translated(f"{self.path}: read"):
            yield self._conn

    # --- recovery -----------------------------------------------------------------------------

    def mark_unfinished_interrupted(self, reason: str) -> list[int]:
        """Every trial (and campaign) left queued, running or paused becomes ``interrupted``.

        Nothing moves by itself after a restart: an interrupted trial continues from its last
        committed row only when someone resumes it. Returns the trial ids.
        """
        now = time.time()
        marks = ",".join("?" * len(_LIVE_STATES))
        with self._tx() as conn:
            ids = [int(r[0]) for r in conn.execute(
                f"SELECT id FROM trials WHERE state IN ({marks}) ORDER BY id", _LIVE_STATES)]
            conn.execute(
                f"UPDATE trials SET state = ?, reason = ?, ended_at = ? "
                f"WHERE state IN ({marks})", (INTERRUPTED, reason, now, *_LIVE_STATES))
            conn.execute(
                f"UPDATE campaigns SET state = ?, reason = ?, ended_at = ? "
                f"WHERE state IN ({marks})", (INTERRUPTED, reason, now, *_LIVE_STATES))
        return ids

    # --- trials -------------------------------------------------------------------------------

    def create_trial(
        self,
        spec: dict[str, Any],
        *,
        section: int,
        direction: str,
        label: str,
        total_rows: int,
        campaign_id: int | None = None,
        campaign_pos: int | None = None,
        state: str = "queued",
    ) -> TrialRecord:
        with self._tx() as conn:
            cur = conn.execute(
                "INSERT INTO trials (campaign_id, campaign_pos, state, section, direction, label,"
                " total_rows, spec_json, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (campaign_id, campaign_pos, state, section, direction, label, total_rows,
                 json.dumps(spec), time.time()),
            )
            trial_id = cur.lastrowid
            _insert_event(conn, EVENT_CREATED, _state_detail(state, label and f"“{label}”"),
                          trial_id=trial_id, campaign_id=campaign_id)
        assert trial_id is not None
        record = self.trial(trial_id)
        assert record is not None
        return record

    def trial(self, trial_id: int) -> TrialRecord | None:
        with self._read() as conn:
            values = conn.execute(f"{_TRIAL_SELECT} WHERE t.id = ?", (trial_id,)).fetchone()
        return None if values is None else _trial_from(values)

    def trials(
        self, *, campaign_id: int | None = None, states: Iterable[str] | None = None,
        section: int | None = None, label: str | None = None, tag: str | None = None,
        newest_first: bool = False, limit: int | None = None, offset: int = 0,
    ) -> list[TrialRecord]:
        """Trials, oldest first (or newest first), filtered: ``label`` matches any part of the
        label, case-insensitively; ``tag`` one whole tag."""
        with self._read() as conn:
            return select_trials(conn, campaign_id=campaign_id, states=states,
                                 section=section, label=label, tag=tag,
                                 newest_first=newest_first, limit=limit, offset=offset)

    def set_trial_state(
        self, trial_id: int, state: str, reason: str = "", *, started: bool = False,
        ended: bool = False,
    ) -> None:
        sets = ["state = ?", "reason = ?"]
        params: list[object] = [state, reason]
        now = time.time()
        if started:
            sets.append("started_at = COALESCE(started_at, ?)")
            params.append(now)
        sets.append("ended_at = ?")
        params.append(now if ended else None)
        self._state_write(f"UPDATE trials SET {', '.join(sets)} WHERE id = ?",
                          (*params, trial_id), trial_id=trial_id,
                          detail=_state_detail(state, reason))

    def _state_write(self, sql: str, params: Sequence[object], *, detail: str,
                     trial_id: int | None = None, campaign_id: int | None = None) -> None:
        """A state change and its event, in one transaction, which must get through a full
        disk: if the disk is full, ``_tx`` gave up the reserve on that very error, so it is
        tried once more, with room."""
        for attempt in (1, 2):
            try:
                with self._tx("state change") as conn:
                    conn.execute(sql, params)
                    _insert_event(conn, EVENT_STATE, detail, trial_id=trial_id,
                                  campaign_id=campaign_id)
                return
            except StoreFull:
                if attempt == 2:
                    raise

    def set_trial_rig(self, trial_id: int, rig: dict[str, Any]) -> None:
        with self._tx() as conn:
            conn.execute("UPDATE trials SET rig_json = ? WHERE id = ?",
                         (json.dumps(rig), trial_id))

    # --- rows ---------------------------------------------------------------------------------

    def insert_row(self, row: TrialRow) -> None:
        """Commit one row; raises :class:`DuplicateRow` if that index is already there."""
        with self._tx(f"row {row.index} of trial {row.trial_id}") as conn:
            try:
                conn.execute(_ROW_INSERT, _row_params(row))
            except sqlite3.IntegrityError as exc:
                if exc.sqlite_errorcode == sqlite3.SQLITE_CONSTRAINT_PRIMARYKEY:
                    raise DuplicateRow(
                        f"trial {row.trial_id} already has a row {row.index}") from exc
                raise

    def row_count(self, trial_id: int) -> int:
        with self._read() as conn:
            return int(conn.execute(
                "SELECT COUNT(*) FROM rows WHERE trial_id = ?", (trial_id,)).fetchone()[0])

    def next_index(self, trial_id: int) -> int:
        """The index of the first step not yet committed (rows are written in order)."""
        with self._read() as conn:
            value = conn.execute(
                "SELECT MAX(idx) FROM rows WHERE trial_id = ?", (trial_id,)).fetchone()[0]
        return 0 if value is None else int(value) + 1

    def rows(self, trial_id: int, *, offset: int = 0, limit: int | None = None) -> list[TrialRow]:
        with self._read() as conn:
            return read_rows(conn, trial_id, offset=offset, limit=limit)

    # --- campaigns ----------------------------------------------------------------------------

    def create_campaign(self, spec: dict[str, Any], *, label: str,
                        identity: dict[str, Any] | None = None) -> CampaignRecord:
        # The notes typed with the spec (the campaign form's) are the campaign's first notes:
        # the history shows and edits them (the spec keeps its own copy, as it was sent).
        notes = spec.get("notes")
        with self._tx() as conn:
            cur = conn.execute(
                "INSERT INTO campaigns (state, label, spec_json, identity_json, created_at, "
                "notes) VALUES ('queued', ?, ?, ?, ?, ?)",
                (label, json.dumps(spec), None if identity is None else json.dumps(identity),
                 time.time(), notes if isinstance(notes, str) else ""),
            )
            campaign_id = cur.lastrowid
            _insert_event(conn, EVENT_CREATED, _state_detail("queued", label and f"“{label}”"),
                          campaign_id=campaign_id)
        assert campaign_id is not None
        record = self.campaign(campaign_id)
        assert record is not None
        return record

    def create_campaign_with_trials(self, spec: dict[str, Any], *, label: str,
                                    trials: Sequence[TrialDraft]) -> tuple[int, list[int]]:
        """A queued campaign and all its queued trials (in order, ``campaign_pos`` 0, 1, ...),
        in one transaction: a crash or a failed write leaves none of it. The campaign's id and
        its trials' ids.

        The same rows and events as :meth:`create_campaign` and a :meth:`create_trial` per
        trial, without reading each back (a 1000-trial campaign takes tens of ms, not a
        second); safe to call from a worker thread.
        """
        notes = spec.get("notes")
        now = time.time()
        # JSON and event texts first: the lock (which the loop's own store calls wait for) is
        # held only for the inserts themselves.
        trial_values = [(pos, d.section, d.direction, d.label, d.total_rows, json.dumps(d.spec))
                        for pos, d in enumerate(trials)]
        details = [_state_detail("queued", d.label and f"“{d.label}”") for d in trials]
        with self._tx("create campaign") as conn:
            cur = conn.execute(
                "INSERT INTO campaigns (state, label, spec_json, identity_json, created_at, "
                "notes) VALUES ('queued', ?, ?, NULL, ?, ?)",
                (label, json.dumps(spec), now, notes if isinstance(notes, str) else ""))
            campaign_id = cur.lastrowid
            assert campaign_id is not None
            _insert_event(conn, EVENT_CREATED, _state_detail("queued", label and f"“{label}”"),
                          campaign_id=campaign_id)
            conn.executemany(
                "INSERT INTO trials (campaign_id, campaign_pos, state, section, direction, "
                "label, total_rows, spec_json, created_at) "
                "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?, ?)",
                [(campaign_id, *values, now) for values in trial_values])
            trial_ids = [int(r[0]) for r in conn.execute(
                "SELECT id FROM trials WHERE campaign_id = ? ORDER BY campaign_pos",
                (campaign_id,))]
            conn.executemany(
                "INSERT INTO events (trial_id, campaign_id, t, kind, detail) "
                "VALUES (?, ?, ?, ?, ?)",
                [(trial_id, campaign_id, now, EVENT_CREATED, detail)
                 for trial_id, detail in zip(trial_ids, details, strict=True)])
        return campaign_id, trial_ids

    def waiting_counts(self, *, except_id: int | None = None) -> tuple[int, int]:
        """``(waiting, held)``: trials queued or paused before they started (the queue), and
        the paused ones among them; ``except_id`` (the running trial) left out. One query:
        ``/api/status`` asks often, and a 1000-trial queue is no reason to read every trial."""
        sql = ("SELECT COUNT(*), COALESCE(SUM(state = 'paused'), 0) FROM trials "
               "WHERE (state = 'queued' OR (state = 'paused' AND started_at IS NULL)) "
               "AND id IS NOT ?")
        with self._read() as conn:
            waiting, held = conn.execute(sql, (except_id,)).fetchone()
        return int(waiting), int(held)

    def campaign(self, campaign_id: int) -> CampaignRecord | None:
        with self._read() as conn:
            values = conn.execute(f"{_CAMPAIGN_SELECT} WHERE id = ?", (campaign_id,)).fetchone()
        return None if values is None else _campaign_from(values)

    def campaigns(
        self, *, states: Iterable[str] | None = None, label: str | None = None,
        tag: str | None = None, newest_first: bool = False,
    ) -> list[CampaignRecord]:
        """Campaigns, oldest first (or newest first), filtered as :meth:`trials` does."""
        with self._read() as conn:
            return select_campaigns(conn, states=states, label=label, tag=tag,
                                    newest_first=newest_first)

    def set_campaign_state(self, campaign_id: int, state: str, reason: str = "", *,
                           started: bool = False, ended: bool = False) -> None:
        sets = ["state = ?", "reason = ?", "ended_at = ?"]
        params: list[object] = [state, reason, time.time() if ended else None]
        if started:
            sets.append("started_at = COALESCE(started_at, ?)")
            params.append(time.time())
        self._state_write(f"UPDATE campaigns SET {', '.join(sets)} WHERE id = ?",
                          (*params, campaign_id), campaign_id=campaign_id,
                          detail=_state_detail(state, reason))

    def set_campaign_identity(self, campaign_id: int, identity: dict[str, Any]) -> None:
        with self._tx() as conn:
            conn.execute("UPDATE campaigns SET identity_json = ? WHERE id = ?",
                         (json.dumps(identity), campaign_id))

    # --- notes, tags and events ----------------------------------------------------------------

    def annotate_trial(self, trial_id: int, *, notes: str | None = None,
                       tags: Sequence[str] | None = None) -> None:
        """Set a trial's notes and/or tags (``None`` leaves one as it is); logged as an event."""
        self._annotate("trials", notes, tags, trial_id=trial_id)

    def annotate_campaign(self, campaign_id: int, *, notes: str | None = None,
                          tags: Sequence[str] | None = None) -> None:
        self._annotate("campaigns", notes, tags, campaign_id=campaign_id)

    def _annotate(self, table: str, notes: str | None, tags: Sequence[str] | None, *,
                  trial_id: int | None = None, campaign_id: int | None = None) -> None:
        sets: list[str] = []
        params: list[object] = []
        changed: list[str] = []
        if notes is not None:
            sets.append("notes = ?")
            params.append(notes)
            changed.append("notes")
        if tags is not None:
            sets.append("tags_json = ?")
            params.append(json.dumps(list(tags)))
            changed.append("tags " + (", ".join(tags) if tags else "(none)"))
        if not sets:
            return
        row_id = trial_id if trial_id is not None else campaign_id
        with self._tx("annotation") as conn:
            conn.execute(f"UPDATE {table} SET {', '.join(sets)} WHERE id = ?", (*params, row_id))
            _insert_event(conn, EVENT_ANNOTATED, "; ".join(changed), trial_id=trial_id,
                          campaign_id=campaign_id)

    def add_event(self, kind: str, detail: str = "", *, trial_id: int | None = None,
                  campaign_id: int | None = None) -> None:
        with self._tx("event") as conn:
            _insert_event(conn, kind, detail, trial_id=trial_id, campaign_id=campaign_id)

    def trial_events(self, trial_id: int) -> list[EventRecord]:
        with self._read() as conn:
            return select_trial_events(conn, trial_id)

    def campaign_events(self, campaign_id: int) -> list[EventRecord]:
        """The campaign's own events (its trials' are theirs)."""
        with self._read() as conn:
            return select_campaign_events(conn, campaign_id)

    # --- calibrations ---------------------------------------------------------------------------

    def save_calibration(self, kind: str, data: dict[str, Any]) -> int:
        with self._tx() as conn:
            cur = conn.execute(
                "INSERT INTO calibrations (kind, created_at, data_json) VALUES (?, ?, ?)",
                (kind, time.time(), json.dumps(data)))
        assert cur.lastrowid is not None
        return cur.lastrowid

    def latest_calibration(self, kind: str) -> dict[str, Any] | None:
        with self._read() as conn:
            values = conn.execute(
                "SELECT data_json FROM calibrations WHERE kind = ? ORDER BY id DESC LIMIT 1",
                (kind,)).fetchone()
        return None if values is None else _json_or_none(values[0])

    # --- maintenance --------------------------------------------------------------------------

    def integrity_check(self) -> str:
        with self._read() as conn:
            return str(conn.execute("PRAGMA integrity_check").fetchone()[0])


def _insert_event(conn: sqlite3.Connection, kind: str, detail: str, *,
                  trial_id: int | None = None, campaign_id: int | None = None) -> None:
    conn.execute("INSERT INTO events (trial_id, campaign_id, t, kind, detail) "
                 "VALUES (?, ?, ?, ?, ?)", (trial_id, campaign_id, time.time(), kind, detail))


def _text_filters(where: list[str], params: list[object], prefix: str, label: str | None,
                  tag: str | None) -> None:
    """``label``: any part of it, case-insensitively (``instr``: no LIKE wildcards to escape);
    ``tag``: one whole tag of the JSON list."""
    if label:
        where.append(f"instr(lower({prefix}label), lower(?)) > 0")
        params.append(label)
    if tag:
        where.append(f"EXISTS (SELECT 1 FROM json_each({prefix}tags_json) WHERE value = ?)")
        params.append(tag)


def read_rows(conn: sqlite3.Connection, trial_id: int, *, offset: int = 0,
              limit: int | None = None) -> list[TrialRow]:
    """Rows of one trial in index order, from any connection."""
    return [_row_from(v) for v in conn.execute(
        f"SELECT {_ROW_COLUMNS} FROM rows WHERE trial_id = ? ORDER BY idx LIMIT ? OFFSET ?",
        (trial_id, -1 if limit is None else limit, offset))]


def iter_rows(conn: sqlite3.Connection, trial_id: int, *, offset: int = 0,
              limit: int | None = None, chunk: int = 500) -> Iterator[list[TrialRow]]:
    """:func:`read_rows` ``chunk`` rows at a time: a long page never lives whole as objects
    (each chunk is garbage before the next is read; a big live heap makes every full garbage
    collection, which holds the GIL, longer)."""
    cursor = conn.execute(
        f"SELECT {_ROW_COLUMNS} FROM rows WHERE trial_id = ? ORDER BY idx LIMIT ? OFFSET ?",
        (trial_id, -1 if limit is None else limit, offset))
    while batch := cursor.fetchmany(chunk):
        yield [_row_from(v) for v in batch]


def read_trial(conn: sqlite3.Connection, trial_id: int) -> TrialRecord | None:
    values = conn.execute(f"{_TRIAL_SELECT} WHERE t.id = ?", (trial_id,)).fetchone()
    return None if values is None else _trial_from(values)


def read_campaign(conn: sqlite3.Connection, campaign_id: int) -> CampaignRecord | None:
    values = conn.execute(f"{_CAMPAIGN_SELECT} WHERE id = ?", (campaign_id,)).fetchone()
    return None if values is None else _campaign_from(values)


def read_campaign_trials(conn: sqlite3.Connection, campaign_id: int) -> list[TrialRecord]:
    return [_trial_from(v) for v in conn.execute(
        f"{_TRIAL_SELECT} WHERE t.campaign_id = ? ORDER BY t.campaign_pos, t.id",
        (campaign_id,))]


def select_trials(
    conn: sqlite3.Connection, *, campaign_id: int | None = None,
    states: Iterable[str] | None = None, section: int | None = None, label: str | None = None,
    tag: str | None = None, newest_first: bool = False, limit: int | None = None,
    offset: int = 0,
) -> list[TrialRecord]:
    """:meth:`Store.trials` on any connection."""
    where: list[str] = []
    params: list[object] = []
    if campaign_id is not None:
        where.append("t.campaign_id = ?")
        params.append(campaign_id)
    if states is not None:
        wanted = list(states)
        where.append(f"t.state IN ({','.join('?' * len(wanted))})")
        params.extend(wanted)
    if section is not None:
        where.append("t.section = ?")
        params.append(section)
    _text_filters(where, params, "t.", label, tag)
    sql = _TRIAL_SELECT + (f" WHERE {' AND '.join(where)}" if where else "")
    if newest_first:
        order = " ORDER BY t.id DESC"
    else:
        order = (" ORDER BY t.campaign_pos, t.id" if campaign_id is not None
                 else " ORDER BY t.id")
    order += " LIMIT ? OFFSET ?"
    params.extend((-1 if limit is None else limit, offset))
    return [_trial_from(v) for v in conn.execute(sql + order, params)]


def select_campaigns(
    conn: sqlite3.Connection, *, states: Iterable[str] | None = None, label: str | None = None,
    tag: str | None = None, newest_first: bool = False,
) -> list[CampaignRecord]:
    """:meth:`Store.campaigns` on any connection."""
    where: list[str] = []
    params: list[object] = []
    if states is not None:
        wanted = list(states)
        where.append(f"state IN ({','.join('?' * len(wanted))})")
        params.extend(wanted)
    _text_filters(where, params, "", label, tag)
    sql = _CAMPAIGN_SELECT + (f" WHERE {' AND '.join(where)}" if where else "")
    sql += " ORDER BY id DESC" if newest_first else " ORDER BY id"
    return [_campaign_from(v) for v in conn.execute(sql, params)]


def select_trial_events(conn: sqlite3.Connection, trial_id: int) -> list[EventRecord]:
    return [_event_from(v) for v in conn.execute(
        f"{_EVENT_SELECT} WHERE trial_id = ? ORDER BY id", (trial_id,))]


def select_campaign_events(conn: sqlite3.Connection, campaign_id: int) -> list[EventRecord]:
    """The campaign's own events (its trials' are theirs), on any connection."""
    return [_event_from(v) for v in conn.execute(
        f"{_EVENT_SELECT} WHERE campaign_id = ? AND trial_id IS NULL ORDER BY id",
        (campaign_id,))]
