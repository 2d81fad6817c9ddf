"""`cdmsense serve` on a data directory it cannot use says so and exits 1: no traceback.

Each disk is a tmpfs only the daemon sees (``support.private_disk``): a 16 kB one, where
the lock and token fit but the database does not (SQLite answers "disk I/O error", which
732e151 let out as a traceback), and a read-only one.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from support.private_disk import private_disk_or_skip


def serve(wrapper: list[str], data: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*wrapper, sys.executable, "-m", "cdmsense.cli", "serve", "--port", "0", "--rig",
         "sim", "--camera", "none", "--data-dir", str(data)],
        capture_output=True, text=True, timeout=60, check=False,
        env={"PATH": "/usr/bin:/bin", "CDMSENSE_TOKEN": "promises-attack-token-0123"})


@pytest.mark.parametrize(("size", "remount", "says"), [
    ("16k", "", "is its disk full or read-only"),
    ("1m", " && mkdir \"$0/data\" && mount -o remount,ro \"$0\"", "Read-only file system"),
], ids=["full", "read-only"])
def test_serve_on_a_data_directory_it_cannot_write_names_it_and_exits_1(
        tmp_path: Path, size: str, remount: str, says: str) -> None:
    mount, wrapper = private_disk_or_skip(tmp_path, size=size)
    if remount:
        wrapper = [*wrapper[:-2], wrapper[-2].replace(' && exec "$@"', remount + ' && exec "$@"'),
                   wrapper[-1]]
    done = serve(wrapper, mount / "data")
    out = done.stdout + done.stderr
    assert done.returncode == 1, (done.returncode, out[-3000:])
    assert "Traceback" not in out, out[-3000:]
    error = [line for line in out.splitlines() if line.startswith("Error: ")]
    assert len(error) == 1 and str(mount / "data") in error[0] and says in error[0], out[-3000:]
