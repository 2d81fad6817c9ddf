"""The command line's answer to a file it cannot write: the file and the cause, not a traceback.

``cdmsense sim-dataset``, ``adapt``, ``export-rosbag`` and the others write their outputs
where the user says; a full disk (or a read-only one, or no permission) is the user's to fix,
so it is said as such: ``Error: …/out/paper/trial-001.csv: the disk is full (No space left on
device)``, exit code 1.
"""

from __future__ import annotations

import errno
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import click

FULL = (errno.ENOSPC, errno.EDQUOT)


def describe(exc: OSError) -> str:
    """``exc`` as the user needs it: which file, and why."""
    where = f"{exc.filename}: " if exc.filename else ""
    why = exc.strerror or type(exc).__name__
    if exc.errno in FULL:
        return f"{where}the disk is full ({why}); make room and run it again"
    return f"{where}{why}"


def describe_store_error(data_dir: Path, exc: sqlite3.Error) -> str:
    """The daemon's store could not be opened at start-up (SQLite says only "disk I/O error"
    on a full disk): which directory, SQLite's words, and the room left there."""
    try:
        free = f"{shutil.disk_usage(data_dir).free // 1024} kB free there"
    except OSError:
        free = "its free space unknown"
    return (f"the store in the data directory {data_dir} could not be opened ({exc}; "
            f"{free}): is its disk full or read-only? Make room or choose another "
            "--data-dir, and start it again")


class Commands(click.Group):
    """A group whose commands' file errors end as a :class:`click.ClickException`."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except OSError as exc:
            raise click.ClickException(describe(exc)) from exc
