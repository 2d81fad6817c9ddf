"""The Foxglove server has no token check (issue 16): a non-loopback bind is refused without
``--foxglove-allow-remote``, by the daemon's command line too, before anything listens."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cdmsense.live.foxglove_bridge import FoxgloveConfigError, check_bind


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "::1", "127.0.0.2"])
def test_loopback_needs_no_flag(host: str) -> None:
    check_bind(host, allow_remote=False)


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20"])
def test_elsewhere_needs_the_flag(host: str) -> None:
    with pytest.raises(FoxgloveConfigError, match="--foxglove-allow-remote"):
        check_bind(host, allow_remote=False)
    check_bind(host, allow_remote=True)


def test_the_daemon_refuses_to_start_a_public_foxglove_server(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "cdmsense.cli", "serve", "--rig", "sim", "--port", "0",
         "--data-dir", str(tmp_path), "--foxglove-port", "0", "--foxglove-host", "0.0.0.0"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    assert "no token check" in done.stderr and "--foxglove-allow-remote" in done.stderr
    assert "Uvicorn running" not in done.stderr  # refused before anything listened
