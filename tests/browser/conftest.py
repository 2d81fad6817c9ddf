"""Browser tests: the real daemon as a subprocess, the dashboard in headless Chromium.

The fixtures live here; the helpers the tests import are in ``support.browser``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest
import pytest_asyncio
from playwright.async_api import Browser, async_playwright

from support.browser import CHROMIUM, CHROMIUM_ARGS, ExternalDaemon, chromium_present, rig_ready
from support.ci import in_ci
from support.daemon import PATIENT_TWIN, DaemonProcess, running_daemon, wait_until

HERE = Path(__file__).parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Each browser module's tests share one event loop, so that they can share one Chromium
    (``browser``). Without Chromium the browser tests are skipped, but in CI (``CI=true``) they
    fail: .ci/run installs it (scripts/install-system-deps.sh), so its absence there is a
    fault."""
    module_loop = pytest.mark.asyncio(loop_scope="module")
    for item in items:
        if item.path.parent == HERE and pytest_asyncio.is_async_test(item):
            item.add_marker(module_loop, append=False)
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


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def module_chromium() -> AsyncIterator[Browser]:
    """One Chromium (and one Playwright driver) for a module's tests: starting both cost about
    0.7 s a test on the idle machine, more under load, for 138 tests."""
    if not chromium_present():  # only in CI: elsewhere these tests were skipped
        pytest.fail(f"Chromium missing in CI: no {CHROMIUM} (scripts/install-system-deps.sh "
                    "installs it)")
    async with async_playwright() as pw:
        b = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            await b.close()


@pytest_asyncio.fixture(loop_scope="module")
async def browser(module_chromium: Browser) -> AsyncIterator[Browser]:
    """The module's Chromium, with nothing open: every context (and page) a test opened is
    closed after it, so no page of one test streams or draws during the next."""
    assert module_chromium.is_connected(), "Chromium died during an earlier test of this module"
    assert not module_chromium.contexts, "a context was left open before this test"
    yield module_chromium
    for context in list(module_chromium.contexts):
        with contextlib.suppress(Exception):  # a page the test crashed on purpose, say
            await context.close()
