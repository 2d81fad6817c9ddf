"""Browser tests: the real daemon as a subprocess, the dashboard in headless Chromium.

The fixtures live here; the helpers the tests import are in ``support.browser``.
"""

from __future__ import annotations

import os
from collections.abc import AsyncIterator, Iterator

import pytest
from playwright.async_api import Browser, async_playwright

from support.browser import CHROMIUM, CHROMIUM_ARGS, ExternalDaemon, chromium_present, rig_ready
from support.ci import in_ci
from support.daemon import PATIENT_TWIN, DaemonProcess, running_daemon, wait_until


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Without Chromium the browser tests are skipped, but in CI (``CI=true``) they fail:
    .ci/run installs it (scripts/install-system-deps.sh), so its absence there is a fault."""
    if chromium_present() or in_ci():
        return
    skip = pytest.mark.skip(reason=f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    for item in items:
        if "browser" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="module")
def daemon(request: pytest.FixtureRequest,
           tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    """One daemon on the twin for the module (each test leaves the actuators at 0).

    The twin's watchdog is ``support.daemon.PATIENT_TWIN``'s. A module's ``DAEMON_ENV`` (a
    dict) is added to the daemon's environment: a module whose tests are not about how long
    the rig takes sets it to ``support.daemon.FAST_TWIN``.
    ``CDMSENSE_BROWSER_DAEMON="http://127.0.0.1:PORT TOKEN"`` points the tests at a running
    daemon instead (one wired differently, say).
    """
    external = os.environ.get("CDMSENSE_BROWSER_DAEMON")
    if external:
        url, token = external.split()
        yield ExternalDaemon(url.rstrip("/"), token)  # type: ignore[misc]
        return
    env = {**PATIENT_TWIN, **getattr(request.module, "DAEMON_ENV", {})}
    with running_daemon(tmp_path_factory.mktemp("daemon"), "--rig", "sim", env=env) as d:
        assert wait_until(lambda: rig_ready(d), 15), d.log_text()
        yield d


@pytest.fixture
async def browser() -> AsyncIterator[Browser]:
    if not chromium_present():  # only in CI: elsewhere these tests were skipped
        pytest.fail(f"Chromium missing in CI: no {CHROMIUM} (scripts/install-system-deps.sh "
                    "installs it)")
    async with async_playwright() as pw:
        b = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            await b.close()
