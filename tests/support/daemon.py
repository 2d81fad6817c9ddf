"""Start the real daemon (``cdmsense serve``) as a subprocess on a free port, as a user would."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

URL_RE = re.compile(r"(http://127\.0\.0\.1:(\d+))/\?token=(\S+)")
TEST_TOKEN = "integration-test-token-0123"

# The daemon's environment for a twin 10x faster than real time, for a test about what the
# daemon does and keeps rather than how long it takes: moves, slides, scans and the samples of a
# trial's steps come 10x sooner (the twin's 20 Hz are 200 Hz of wall time). The twin's watchdog
# counts twin time, so it is set to 60 s of it (6 s of wall time): the daemon's pings, every
# 0.5 s of wall time, keep it quiet as they do at 1x. The daemon's own timings (settle times,
# the link's silence, timeouts) stay in wall time. Not for a test of rates or wall-clock bounds.
FAST_TWIN: dict[str, str] = {"CDMSENSE_SIM_TIME_SCALE": "10", "CDMSENSE_SIM_WATCHDOG_S": "60"}
# The twin at its own pace with its firmware watchdog at 60 s, for the dashboard's tests (none of
# them is about the watchdog: tests/firmware, tests/integration and the twin's unit tests are).
# A starved machine holds the daemon's pings and the twin's reads past the firmware's 2 s, and
# one trip latches the e-stop for the rest of a module (a machine ~3x slower than usual tripped
# it in most browser modules; the watchdog is a real e-stop, as it must be).
PATIENT_TWIN: dict[str, str] = {"CDMSENSE_SIM_WATCHDOG_S": "60"}


@dataclass
class DaemonProcess:
    proc: subprocess.Popen[str]
    base_url: str
    token: str
    data_dir: Path
    output: list[str] = field(default_factory=list)
    pump: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.base_url.rsplit(":", 1)[1])

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def client(self, **kwargs: object) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=10.0, **kwargs)  # type: ignore[arg-type]

    def log_text(self) -> str:
        return "".join(self.output)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.pump is not None:
            self.pump.join(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode


def _pump(stream: object, sink: list[str]) -> None:
    for line in iter(stream.readline, ""):  # type: ignore[attr-defined]
        sink.append(line)


@contextmanager
def running_daemon(
    data_dir: Path,
    *args: str,
    env: dict[str, str] | None = None,
    token: str | None = TEST_TOKEN,
    startup_timeout_s: float = 30.0,
    wrapper: Sequence[str] = (),
) -> Iterator[DaemonProcess]:
    """``cdmsense serve --port 0 --data-dir DIR ARGS`` until the with-block ends (SIGTERM)."""
    daemon = start_daemon(data_dir, *args, env=env, token=token,
                          startup_timeout_s=startup_timeout_s, wrapper=wrapper)
    try:
        yield daemon
    finally:
        daemon.stop()


def start_daemon(
    data_dir: Path,
    *args: str,
    env: dict[str, str] | None = None,
    token: str | None = TEST_TOKEN,
    startup_timeout_s: float = 30.0,
    wrapper: Sequence[str] = (),
) -> DaemonProcess:
    """Start the daemon; ``wrapper`` is a command line it runs under (which must ``exec`` it,
    so that the process is the daemon's)."""
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    full_env["PYTHONUNBUFFERED"] = "1"
    if token is not None:
        full_env["CDMSENSE_TOKEN"] = token
    full_env.update(env or {})
    cmd: Sequence[str] = [*wrapper, sys.executable, "-m", "cdmsense.cli", "serve", "--port",
                          "0", "--data-dir", str(data_dir), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=full_env)
    output: list[str] = []
    pump = threading.Thread(target=_pump, args=(proc.stdout, output), daemon=True)
    pump.start()
    deadline = time.monotonic() + startup_timeout_s
    while time.monotonic() < deadline:
        for line in list(output):
            match = URL_RE.search(line)
            if match:
                return DaemonProcess(proc, match.group(1), match.group(3), data_dir, output, pump)
        if proc.poll() is not None:
            pump.join(5)
            if proc.stdout is not None:
                proc.stdout.close()
            raise RuntimeError(f"daemon exited with {proc.returncode}:\n{''.join(output)}")
        time.sleep(0.05)
    proc.kill()
    proc.wait(5)
    pump.join(5)
    if proc.stdout is not None:
        proc.stdout.close()
    raise RuntimeError(f"daemon did not print its URL in {startup_timeout_s} s:\n"
                       + "".join(output))


def wait_until(predicate: object, timeout_s: float, interval_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(interval_s)
    return False


SHORT_TRIAL: dict[str, Any] = {"direction": "positive", "max_steps": 100, "increment": 10,
                               "settle_s": 0.05, "samples_per_step": 2,
                               "frames_per_step": 0}  # 21 rows a trial


def connected(client: httpx.Client) -> bool:
    return bool(client.get("/api/status").json()["rig"]["connected"])


def rows_of(client: httpx.Client, trial_id: int) -> list[dict[str, Any]]:
    body = client.get(f"/api/trials/{trial_id}/rows").json()
    rows: list[dict[str, Any]] = body["rows"]
    return rows
