"""The real daemon as a subprocess on the twin behind a real pty, talked to like a client."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from support.daemon import running_daemon, start_daemon, wait_until

pytestmark = pytest.mark.slow


def status(client: httpx.Client) -> dict:  # type: ignore[type-arg]
    response = client.get("/api/status")
    assert response.status_code == 200
    return response.json()  # type: ignore[no-any-return]


@pytest.mark.serial
def test_health_status_move_and_rate(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon, daemon.client() as client:
        assert client.get("/api/health").json()["status"] == "ok"
        assert wait_until(lambda: status(client)["rig"]["connected"], 10)
        rig = status(client)["rig"]
        assert rig["hello"]["protocol"] == 1 and "slide" in rig["hello"]["caps"]

        # Samples arrive at the configured 20 Hz (seq counts them; measure over ~2 s).
        s0, t0 = rig["latest_sample"]["seq"], time.monotonic()
        time.sleep(2.0)
        rig = status(client)["rig"]
        rate_hz = (rig["latest_sample"]["seq"] - s0) / (time.monotonic() - t0)
        assert 17 <= rate_hz <= 23, rate_hz

        moved = client.post("/api/rig/move", json={"actuator": "A", "target": 720, "wait": True},
                            headers=daemon.auth)
        assert moved.status_code == 200, moved.text
        assert wait_until(lambda: status(client)["rig"]["latest_sample"]["ma_steps"] == 720, 2)

        stopped = client.post("/api/rig/stop", headers=daemon.auth)
        assert stopped.status_code == 200
        counters = status(client)["rig"]["counters"]
        assert counters["bad_crc"] == 0 and counters["unparseable"] == 0

        metrics = client.get("/metrics").text
        assert "cdmsense_rig_samples_total" in metrics
        assert "cdmsense_rig_connected 1.0" in metrics


def test_bad_requests_get_clear_4xx(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim") as daemon, daemon.client() as client:
        assert wait_until(lambda: status(client)["rig"]["connected"], 10)
        no_token = client.post("/api/rig/move", json={"actuator": "A", "target": 10})
        assert no_token.status_code == 401
        wrong = client.post("/api/rig/move", json={"actuator": "A", "target": 10},
                            headers={"Authorization": "Bearer wrong-token-xxxxxxxx"})
        assert wrong.status_code == 403
        for body, field in [({"actuator": "A", "target": 1441}, "target"),
                            ({"actuator": "A", "target": -1}, "target"),
                            ({"actuator": "C", "target": 10}, "actuator"),
                            ({"actuator": "A", "target": "10"}, "target"),
                            ({"actuator": "A", "target": 10, "speed": 3}, "speed")]:
            answer = client.post("/api/rig/move", json=body, headers=daemon.auth)
            assert answer.status_code == 422, (body, answer.text)
            assert field in answer.text
        broken = client.post("/api/rig/move", content=b"{not json", headers={
            **daemon.auth, "content-type": "application/json"})
        assert broken.status_code == 422
        huge = client.post("/api/rig/rate", json={"hz": 10**30}, headers=daemon.auth)
        assert huge.status_code == 422
        assert client.get("/api/health", headers={"Host": "evil.example"}).status_code == 400


def test_sigterm_exits_cleanly_and_releases_the_port(tmp_path: Path) -> None:
    link = tmp_path / "rig.tty"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    twin = subprocess.Popen([sys.executable, "-m", "cdmsense.cli", "sim-rig", "--link", str(link)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        assert wait_until(link.exists, 10), "sim-rig did not create its link"
        first = start_daemon(tmp_path / "a", "--rig", str(link))
        with first.client() as client:
            assert wait_until(lambda: status(client)["rig"]["connected"], 10)
        pty_path = os.path.realpath(link)
        fds = os.listdir(f"/proc/{first.proc.pid}/fd")
        assert any(os.path.realpath(f"/proc/{first.proc.pid}/fd/{fd}") == pty_path for fd in fds)
        assert first.stop(signal.SIGTERM) == 0
        assert "Application shutdown complete" in first.log_text()
        # The port is free again: a second daemon opens it and connects.
        with running_daemon(tmp_path / "b", "--rig", str(link)) as second, \
                second.client() as client:
            assert wait_until(lambda: status(client)["rig"]["connected"], 10)
    finally:
        twin.send_signal(signal.SIGINT)
        twin.communicate(timeout=10)
    assert not link.exists(), "sim-rig removes its link when it stops"


def test_refuses_public_bind_without_token(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    result = subprocess.run(
        [sys.executable, "-m", "cdmsense.cli", "serve", "--host", "0.0.0.0", "--port", "0",
         "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=30, env=env)
    assert result.returncode != 0
    assert "CDMSENSE_TOKEN" in result.stderr


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("how", ["blocked", "ignored"])
def test_the_twin_stops_on_sigint_even_when_started_deaf_to_it(tmp_path: Path, how: str
                                                                ) -> None:
    """A blocked signal mask and an ignored signal are inherited across exec: started from a
    thread that blocked SIGINT, or by a parent that ignored it, ``sim-rig`` must still stop on
    Ctrl-C and remove its link (it did not: the twin of two tests here outlived them)."""
    link = tmp_path / "rig.tty"
    started: list[subprocess.Popen[str]] = []

    def start_blocked() -> None:
        if how == "blocked":
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        started.append(subprocess.Popen(
            [sys.executable, "-m", "cdmsense.cli", "sim-rig", "--link", str(link)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=_ignore_sigint if how == "ignored" else None))

    thread = threading.Thread(target=start_blocked)
    thread.start()
    thread.join()
    (twin,) = started
    try:
        assert wait_until(link.exists, 15), "sim-rig did not create its link"
        twin.send_signal(signal.SIGINT)
        twin.communicate(timeout=15)
    finally:
        if twin.poll() is None:
            twin.kill()
            twin.communicate()
    assert twin.returncode == 0
    assert not link.exists()
