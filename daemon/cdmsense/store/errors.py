"""Errors the store raises."""

from __future__ import annotations


class StoreError(Exception):
    """The store cannot do what was asked (schema too new, database unreadable...)."""


class DuplicateRow(StoreError):
    """A row with this trial id and index is already committed."""
