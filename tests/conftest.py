"""Fixtures shared by the whole suite."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest
from hypothesis import settings

# No per-example wall-clock deadline (Hypothesis' default is 200 ms): the suite runs on two
# xdist workers of a shared 2-core machine, where a stall says nothing about the code. What a
# property asserts stays; a test that wants a deadline sets its own with @settings.
settings.register_profile("cdmsense", deadline=None)
settings.load_profile("cdmsense")


@pytest.fixture(autouse=True)
async def _no_leaked_tasks() -> AsyncIterator[None]:
    """Fail any test that leaves asyncio tasks running behind it."""
    yield
    current = asyncio.current_task()
    for _ in range(20):  # give cancelled tasks a few loop turns to finish
        leftovers = [t for t in asyncio.all_tasks() if t is not current and not t.done()]
        if not leftovers:
            return
        await asyncio.sleep(0.01)
    names = ", ".join(sorted(f"{t.get_name()} {t.get_coro()!r}" for t in leftovers))
    for task in leftovers:
        task.cancel()
    pytest.fail(f"test left {len(leftovers)} task(s) running: {names}")


# `make pytest` splits the suite in two invocations; this records what each ran (a no-op
# unless CDMSENSE_TEST_SPLIT is set).
pytest_plugins = ("support.split_record",)
