"""The project's set-up files: `make run` honours PORT/HOST/RIG/CAMERA and CDMSENSE_* alike
(README "The two commands"), and building the package prints no setuptools deprecation banner
(an SPDX licence string, no licence classifiers)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from support.ports import free_port

REPO = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)


def make_run_line(*args: str, **env: str) -> str:
    """The daemon's command line `make run` would run (make -n: nothing is run)."""
    clean = {k: v for k, v in os.environ.items()
             if not k.startswith("CDMSENSE_") and k not in ("HOST", "PORT", "RIG", "CAMERA")}
    out = subprocess.run(["make", "-n", "-s", "-C", str(REPO), "-o", f"{VENV}/.run-installed",
                          f"VENV={VENV}", "run", *args], capture_output=True, text=True,
                         env={**clean, **env}, check=True, timeout=30).stdout
    lines = [line for line in out.splitlines() if "cdmsense serve" in line]
    assert len(lines) == 1, out
    return lines[0]


def test_make_run_defaults_to_the_twin_on_loopback() -> None:
    line = make_run_line()
    assert "--rig sim --camera sim --host 127.0.0.1 --port 8000" in line


def test_make_run_takes_make_variables() -> None:
    line = make_run_line("PORT=8123", "HOST=0.0.0.0", "RIG=/dev/ttyACM0", "CAMERA=0")
    assert "--rig /dev/ttyACM0 --camera 0 --host 0.0.0.0 --port 8123" in line


def test_make_run_takes_the_daemons_own_environment() -> None:
    # The issue: CDMSENSE_PORT was ignored, make's PORT default (8000) overrode it.
    line = make_run_line(CDMSENSE_PORT="9001", CDMSENSE_HOST="127.0.0.2", CDMSENSE_RIG="/tmp/r",
                         CDMSENSE_CAMERA="none")
    assert "--rig /tmp/r --camera none --host 127.0.0.2 --port 9001" in line


def test_make_run_prefers_the_make_variable_when_both_are_given() -> None:
    assert "--port 9002" in make_run_line("PORT=9002", CDMSENSE_PORT="9001")
    assert "--port 9003" in make_run_line(PORT="9003", CDMSENSE_PORT="9001")  # PORT=... make run


@pytest.mark.slow
def test_make_run_serves_on_cdmsense_port(tmp_path: Path) -> None:
    """For real: `CDMSENSE_PORT=N make run` answers on N (the venv is this test's)."""
    port = free_port()
    clean = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    env = {**clean, "CDMSENSE_PORT": str(port), "CDMSENSE_DATA_DIR": str(tmp_path / "data"),
           "CDMSENSE_TOKEN": "make-run-token-0123456789", "CDMSENSE_CAMERA": "none"}
    proc = subprocess.Popen(["make", "-s", "-C", str(REPO), "-o", f"{VENV}/.run-installed",
                             f"VENV={VENV}", "run"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        health = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2)
                break
            except httpx.HTTPError:
                time.sleep(0.3)
        assert health is not None and health.status_code == 200, proc.poll()
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # make and the daemon it started, nothing else
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        assert proc.stdout is not None
        proc.stdout.close()


BANNER_WORDS = ("SetuptoolsDeprecationWarning", "Please consider removing the following "
                "classifiers", "License classifiers are deprecated",
                "`project.license` as a TOML table is deprecated")


def build_wheel_output(project: Path, out: Path) -> str:
    """Everything setuptools prints while building ``project``'s wheel, as pip would build it."""
    code = ("import sys, setuptools.build_meta as b; "
            "print(b.build_wheel(sys.argv[1]))")
    done = subprocess.run([sys.executable, "-c", code, str(out)], cwd=project,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout + done.stderr


def copy_project(to: Path) -> Path:
    to.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, to / name)
    shutil.copytree(REPO / "daemon", to / "daemon",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    return to


@pytest.mark.slow
def test_building_the_package_prints_no_deprecation_banner(tmp_path: Path) -> None:
    output = build_wheel_output(copy_project(tmp_path / "project"), tmp_path / "dist")
    assert not [w for w in BANNER_WORDS if w in output], output[-3000:]
    assert list((tmp_path / "dist").glob("cdmsense-*.whl"))


@pytest.mark.slow
def test_the_banner_check_sees_a_toml_licence_table(tmp_path: Path) -> None:
    # The same check on a project with the old licence table: it must see the banner.
    project = copy_project(tmp_path / "old")
    text = (project / "pyproject.toml").read_text()
    (project / "pyproject.toml").write_text(text.replace('license = "MIT"',
                                                          'license = { text = "MIT" }', 1))
    output = build_wheel_output(project, tmp_path / "dist")
    assert [w for w in BANNER_WORDS if w in output]
