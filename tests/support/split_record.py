"""Records what one pytest invocation collected and selected, for ``make pytest``'s split.

``make pytest`` runs the suite twice: the bulk on several xdist workers (``-m "not serial"``),
then the timing-sensitive ``serial`` tests alone. With ``CDMSENSE_TEST_SPLIT=DIR/STAGE`` set,
every process that collects (each xdist worker, or the one process without xdist) writes
``DIR/STAGE-WORKER.json`` with the node ids it collected before ``-m`` deselected any and the
ones it kept; ``scripts/check_test_split.py DIR`` then checks that the stages together ran
every collected test exactly once. Unset, this does nothing.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

ENV = "CDMSENSE_TEST_SPLIT"
_collected = pytest.StashKey[list[str]]()


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # tryfirst: before the mark plugin deselects by ``-m``.
    config.stash[_collected] = [item.nodeid for item in items]


def pytest_collection_finish(session: pytest.Session) -> None:
    target = os.environ.get(ENV)
    collected = session.config.stash.get(_collected, None)
    if not target or collected is None:  # unset, or the xdist controller (it collects nothing)
        return
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    path = Path(f"{target}-{worker}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"collected": collected, "selected": [item.nodeid for item in session.items]}
    path.write_text(json.dumps(record))
