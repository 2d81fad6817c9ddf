"""A small disk that only one program sees: a tmpfs in its own mount namespace.

``unshare --user --map-root-user --mount`` needs no root where unprivileged user namespaces
are allowed; the program is ``exec``'d by the wrapper, so its pid is the wrapper's, and the
test reaches the tmpfs through ``/proc/PID/root``.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

# Mount a tmpfs on the directory given as $0, then become the program (exec keeps the pid).
MOUNT_THEN_EXEC = 'mount -t tmpfs -o size={size} tmpfs "$0" && exec "$@"'


def private_tmpfs_wrapper(mount: Path, size: str = "24m") -> list[str] | None:
    """The command line that runs a program with its own tmpfs of ``size`` at ``mount``;
    ``None`` if this machine allows no such namespace."""
    if shutil.which("unshare") is None:
        return None
    wrapper = ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
               MOUNT_THEN_EXEC.format(size=size), str(mount)]
    probe = subprocess.run([*wrapper, "true"], capture_output=True, check=False)
    return wrapper if probe.returncode == 0 else None


def private_disk_or_skip(tmp_path: Path, size: str = "24m") -> tuple[Path, list[str]]:
    """``(mount, wrapper)``: an empty directory under ``tmp_path`` and the command line that
    runs a program with its own tmpfs of ``size`` there; the test is skipped, saying why, on a
    machine that allows no such namespace."""
    mount = tmp_path / "disk"
    mount.mkdir()
    wrapper = private_tmpfs_wrapper(mount, size)
    if wrapper is None:
        pytest.skip("a private tmpfs needs `unshare` and unprivileged user namespaces, which "
                    "this machine does not allow")
    return mount, wrapper


def seen_by(pid: int, mount: Path) -> Path:
    """The private tmpfs at ``mount`` as the program ``pid`` sees it (through /proc)."""
    return Path(f"/proc/{pid}/root") / mount.relative_to("/")
