"""A command writing its outputs to a full disk says so and exits 1: no traceback.

``cdmsense sim-dataset`` writes its archive and CSVs to ``--out`` on an 8 kB tmpfs that only
it sees (its own mount namespace, as in ``test_fault_disk.py``); it printed Python's
traceback ending in ``OSError: [Errno 28]``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from support.private_disk import private_disk_or_skip


def test_a_command_on_a_full_disk_names_the_cause_and_exits_1(tmp_path: Path) -> None:
    mount, wrapper = private_disk_or_skip(tmp_path, size="8k")
    done = subprocess.run(
        [*wrapper, sys.executable, "-m", "cdmsense.cli", "sim-dataset", "--out",
         str(mount / "out"), "--sections", "1", "--repeats", "1", "--direction", "positive",
         "--max-steps", "100", "--samples-per-step", "2", "--frames-per-step", "0",
         "--direct"], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 1, (done.returncode, done.stderr[-2000:])
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    assert "Error: " in done.stderr and "the disk is full" in done.stderr, done.stderr
