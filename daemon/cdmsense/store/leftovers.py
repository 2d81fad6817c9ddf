"""What a daemon killed mid-write leaves in its data directory, removed at the next start.

Uploads and archives are written under a temporary name and renamed into place only when
whole, so a kill -9 leaves the temporary one: never served, but kept for good (an upload's
staging folder holds up to 80 MiB). The daemon removes them as it starts, under the data
directory's lock (:mod:`cdmsense.store.datadir`), when none of its own writes can be running.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

log = logging.getLogger(__name__)


def remove_leftovers(folder: Path, pattern: str, what: str) -> list[Path]:
    """Delete the files or folders matching ``pattern`` in ``folder`` (``what`` names them in
    the one warning logged when there were any); the removed paths."""
    removed = sorted(folder.glob(pattern)) if folder.is_dir() else []
    for path in removed:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    if removed:
        log.warning("removed %d %s(s) left in %s by a daemon that stopped while writing them "
                    "(%s)", len(removed), what, folder, ", ".join(p.name for p in removed))
    return removed
