"""Under ``CI=true`` the browser and firmware tests fail, not skip, when their tools are missing
(issue 14): .ci/run installs them, so their absence there is a fault; elsewhere they skip.

Each case runs one such test in a child pytest with a PATH that has no Chromium and no AVR
toolchain (only this venv's bin) and ``CDMSENSE_CHROMIUM`` pointing nowhere.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
CASES = {
    "browser": ("tests/browser/test_csrf.py::test_the_dashboard_runs_under_its_csp",
                "Chromium missing in CI"),
    "firmware": ("tests/firmware/test_firmware_sil.py::test_cold_boot_banner",
                 "firmware toolchain missing in CI"),
}


def _run(test: str, tmp_path: Path, *, ci: bool) -> subprocess.CompletedProcess[str]:
    # Not CI, and not this run's split record or xdist worker name: the inner pytest is not a
    # stage of make pytest (it would overwrite this worker's record of what it collected).
    env = {k: v for k, v in os.environ.items()
           if k != "CI" and k != "CDMSENSE_TEST_SPLIT" and not k.startswith("PYTEST_XDIST")}
    env.update(PATH=str(Path(sys.executable).parent),
               CDMSENSE_CHROMIUM=str(tmp_path / "no-chromium"))
    if ci:
        env["CI"] = "true"
    return subprocess.run([sys.executable, "-m", "pytest", test, "-q", "-p", "no:cacheprovider",
                           "-rfEs"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("kind", sorted(CASES))
def test_missing_tools_fail_in_ci_and_skip_elsewhere(kind: str, tmp_path: Path) -> None:
    test, message = CASES[kind]
    in_ci = _run(test, tmp_path, ci=True)
    assert in_ci.returncode != 0 and message in in_ci.stdout, in_ci.stdout[-2000:]
    elsewhere = _run(test, tmp_path, ci=False)
    assert elsewhere.returncode == 0 and "1 skipped" in elsewhere.stdout, elsewhere.stdout[-2000:]
