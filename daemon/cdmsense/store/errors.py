"""Errors the store raises: callers never see sqlite3's own (nor match on their text)."""

from __future__ import annotations


class StoreError(Exception):
    """The store cannot do what was asked (schema too new, database unreadable...)."""


class StoreWriteError(StoreError):
    """A read or write of the database failed (an I/O error, a locked or corrupt file)."""


class StoreFull(StoreWriteError):
    """The disk (or the database's page limit) is full: SQLite's ``SQLITE_FULL``."""


class StoreBusy(StoreError):
    """Too many reads are under way or waiting (the read pool's bound): try again shortly."""


class DuplicateRow(StoreError):
    """A row with this trial id and index is already committed."""
