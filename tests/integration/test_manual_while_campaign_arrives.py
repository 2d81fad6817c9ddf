"""No manual command is admitted while a campaign is on its way into the queue.

A campaign is expanded and written in worker threads (its one transaction commits at any
instant of the loop's), so a manual MOVE checked just before the commit ran while the campaign
was queued: ``tests/integration/test_estop.py::test_no_manual_move_slips_in_while_a_campaign_\
owns_the_rig`` caught it now and then on a loaded machine. Here the write is held in its worker
(a gate in the store), deterministically: a manual MOVE meanwhile is refused (409, the rig is
the campaign's), and once the campaign is queued the rig stays its until it ends.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path
from typing import Any

import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from support.twin import SMALL, running_app, twin_params, twin_rig

TOKEN = "manual-campaign-token-0123456789ab"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


async def test_a_manual_move_is_refused_while_a_campaign_is_written(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    async with running_app(settings, twin_rig(100.0, twin_params(3))) as daemon:
        store = daemon.services.store
        writing, release = threading.Event(), threading.Event()
        write = store.create_campaign_with_trials

        def held_write(*args: Any, **kwargs: Any) -> Any:
            writing.set()
            release.wait(20)  # gives up: the old code's MOVE never waits for it
            return write(*args, **kwargs)

        monkeypatch.setattr(store, "create_campaign_with_trials", held_write)
        move = {"actuator": "B", "target": 0, "timeout_s": 10}
        assert (await daemon.client.post("/api/rig/move", json=move, headers=AUTH)
                ).status_code == 200  # the rig is free before
        body = {"sections": [1], "repeats": 1, **SMALL, "max_steps": 20}
        posting = asyncio.create_task(daemon.client.post("/api/campaigns", json=body,
                                                         headers=AUTH))
        assert await asyncio.to_thread(writing.wait, 20)
        meanwhile = await daemon.client.post("/api/rig/move", json=move, headers=AUTH)
        release.set()
        created = await posting
        assert created.status_code == 201, created.text
        assert meanwhile.status_code == 409, meanwhile.text
        assert "a campaign is being queued" in meanwhile.json()["detail"]
        await daemon.services.trials.wait_campaign(created.json()["id"], timeout_s=30)
        assert (await daemon.client.post("/api/rig/move", json=move, headers=AUTH)
                ).status_code == 200  # and free again once it ended
