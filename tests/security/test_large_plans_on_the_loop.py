"""An authenticated campaign of 200 patterned trials does not stall the daemon (issue 12, 2).

An 18 kB body, 200 explicit ``holds`` trials of 5800 rows each: counting them built every step
plan on the event loop, 9 s for ``POST /api/campaigns/plan`` and again for ``POST
/api/campaigns``, and ``/api/health`` stalled as long (the running trial's rig link with it).
The real daemon; health is probed every 10 ms meanwhile. The bound is generous (1 s, against
9 s before) so that a loaded test machine does not fail it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from support.daemon import DaemonProcess, running_daemon

pytestmark = pytest.mark.slow

TRIALS = [{"section": 1 + i % 5, "max_steps": 1440, "increment": 1, "pattern": "holds",
           "pattern_seed": i} for i in range(200)]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with running_daemon(tmp_path_factory.mktemp("plans"), "--rig", "sim",
                        "--camera", "none") as daemon:
        yield daemon


def test_health_answers_while_a_large_patterned_campaign_is_planned_and_created(
        daemon: DaemonProcess) -> None:
    slowest: list[float] = []
    done = threading.Event()

    def probe() -> None:
        with httpx.Client(base_url=daemon.base_url, timeout=30) as client:
            while not done.is_set():
                start = time.perf_counter()
                assert client.get("/api/health").status_code == 200
                slowest.append(time.perf_counter() - start)
                time.sleep(0.01)

    prober = threading.Thread(target=probe)
    prober.start()
    try:
        time.sleep(0.3)
        with httpx.Client(base_url=daemon.base_url, timeout=60) as client:
            plan = client.post("/api/campaigns/plan", json={"trials": TRIALS},
                               headers=daemon.auth)
            assert plan.status_code == 200, plan.text
            assert plan.json()["rows"] == 200 * 5802
            created = client.post("/api/campaigns", json={"trials": TRIALS},
                                  headers=daemon.auth)
            assert created.status_code == 201, created.text
            abort = client.post(f"/api/campaigns/{created.json()['id']}/abort",
                                headers=daemon.auth)
            assert abort.status_code == 200, abort.text
        time.sleep(0.3)
    finally:
        done.set()
        prober.join(30)
    assert len(slowest) > 10
    assert max(slowest) < 1.0, f"/api/health took {max(slowest):.2f} s at worst"
