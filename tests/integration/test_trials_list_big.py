"""``GET /api/trials`` with a big campaign queued reads the queue once, not once a trial.

Each listed trial that waits says where it stands in the queue; working that out afresh for
every trial read the whole queue once a trial: with a 1000-trial campaign queued, the dashboard's
trial list held the event loop for tens of seconds (3000 trials: five minutes). The answers must
stay what they were: the same as asking for each trial on its own.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.api.app import create_app
from cdmsense.compose import build_services
from cdmsense.config import Settings
from cdmsense.trials import CampaignSpec
from cdmsense.trials import reads as reads_module


async def test_listing_every_trial_reads_the_queue_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr("trials-list-token-0123456789"),
                        rig="sim", camera="none", web_dir=tmp_path / "web")
    services = build_services(settings)  # no lifespan: nothing starts, the queue stays put
    app = create_app(settings, services)
    try:
        campaign = services.trials.submit_campaign(
            CampaignSpec(label="big", sections=[1, 2, 3, 4, 5], repeats=20))
        reads: list[int] = []
        # The list is read off the loop (trials/reads.py), the on-loop answers through the
        # store: every trial list read of either is counted.
        trials: Callable[..., Any] = services.store.trials
        select: Callable[..., Any] = reads_module.select_trials

        def counted(*args: Any, **kwargs: Any) -> Any:
            reads.append(1)
            return trials(*args, **kwargs)

        def counted_select(*args: Any, **kwargs: Any) -> Any:
            reads.append(1)
            return select(*args, **kwargs)

        services.store.trials = counted  # type: ignore[method-assign]
        monkeypatch.setattr(reads_module, "select_trials", counted_select)
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://127.0.0.1") as client:
            listed = (await client.get("/api/trials")).json()
            assert len(reads) <= 2, len(reads)  # the list and the queue; was 101
            assert len(listed) == 100
            assert [t["queue"]["position"] for t in listed] == list(range(1, 101))
            for one in (listed[0], listed[57], listed[-1]):
                assert (await client.get(f"/api/trials/{one['id']}")).json() == one
        services.trials.abort_campaign(campaign.id)
    finally:
        services.store.close()
