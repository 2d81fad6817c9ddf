"""Schemathesis against the daemon's own OpenAPI schema: every operation, with the token.

No 5xx for any generated input, and every response as documented (status code, content type,
schema). Bounded in examples per operation and in time; the daemon runs on the twin.

Schemathesis' "positive data accepted" check is left out: some rules span fields (max_steps a
multiple of increment) and JSON Schema cannot say so; such a request gets a 422 that names the
field, which the explicit bad-input tests check.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis import checks

from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = pytest.mark.slow

EXAMPLES_PER_OPERATION = 12
MAX_WAIT_S = 1.0  # s: the longest wait a generated MOVE, SLIDE or HOME may ask for


# The twin runs 10x fast: a generated MOVE, SLIDE or HOME with ``wait: true`` waits for the twin
# to get there (up to 3.6 s for the full 1440 steps at 400 steps/s), and such waits made this
# test's time swing between 5 and 67 s with the examples drawn. Its watchdog is set to 60 s of
# twin time, so the daemon's pings (every 0.5 s) still keep it quiet.
# The twin at its own pace with its watchdog at 60 s: a generated RATE goes up to 500 Hz, which
# the daemon must keep up with; the 10x twin made that 5000 lines/s, and a command's ACK queued
# behind the samples missed its 1 s (504s a CI run and a quiet one saw).
TWIN = {"CDMSENSE_SIM_WATCHDOG_S": "60"}


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with running_daemon(tmp_path_factory.mktemp("fuzz"), "--rig", "sim",
                        env=TWIN) as daemon:
        with daemon.client() as client:
            assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 15)
        yield daemon


@pytest.fixture(scope="module")
def api_schema(daemon: DaemonProcess) -> schemathesis.BaseSchema:
    return schemathesis.openapi.from_url(f"{daemon.base_url}/openapi.json")


def cap_wait(case: schemathesis.Case) -> None:
    """A generated ``timeout_s`` over :data:`MAX_WAIT_S` is cut to it: a SLIDE with ``wait`` to a
    target the rack takes long to reach waits its whole timeout (up to 60 s), which says nothing
    more about the answer than a short one does."""
    body = case.body
    if isinstance(body, dict):
        timeout = body.get("timeout_s")
        if isinstance(timeout, int | float) and not isinstance(timeout, bool) \
                and timeout > MAX_WAIT_S:
            body["timeout_s"] = MAX_WAIT_S


def test_api_never_fails_and_answers_as_documented(api_schema: schemathesis.BaseSchema,
                                                   daemon: DaemonProcess) -> None:
    # Driven by hand rather than through schemathesis' pytest plugin, which does not load on
    # this pytest: one hypothesis run per operation, failures collected and reported together.
    failures: dict[str, str] = {}
    operations = 0
    for result in api_schema.get_all_operations():
        operation = result.ok()
        operations += 1

        @given(case=operation.as_strategy())
        @settings(max_examples=EXAMPLES_PER_OPERATION, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck), phases=[Phase.generate])
        def fuzz(case: schemathesis.Case) -> None:
            cap_wait(case)
            case.call_and_validate(headers=daemon.auth, timeout=30,
                                   excluded_checks=[checks.positive_data_acceptance])

        try:
            fuzz()
        except Exception as exc:  # report every failing operation, not just the first
            failures[operation.label] = f"{type(exc).__name__}: {exc}"[:2000]
    assert operations >= 5
    assert not failures, "\n\n".join(f"{k}\n{v}" for k, v in failures.items())
