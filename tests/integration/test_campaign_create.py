"""Creating a big campaign: all or nothing, and an e-stop during it holds it (in-process twin).

``TrialManager.create_campaign`` (what ``POST /api/campaigns`` calls) expands the spec and writes
the campaign with every trial in worker threads, in one transaction; ``submit_campaign`` does the
same on the caller's thread. A write that fails part-way (the disk full) must leave no campaign
and no trial behind; a latch that engages while the campaign is being created must hold it like
every other queued campaign.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from pathlib import Path
from typing import Any

import pytest

from cdmsense.estop import EStopLatched
from cdmsense.store import DB_FILENAME, Store, StoreError
from cdmsense.trials import CampaignSpec
from cdmsense.trials.views import CampaignView
from support.twin import Bench, bench

BIG = CampaignSpec(label="big", depths=[10.0 + i for i in range(50)], repeats=20)


def _nothing_stored(store: Store) -> None:
    assert store.campaigns() == []
    assert store.trials() == []
    with contextlib.closing(store.reader()) as conn:
        assert conn.execute("SELECT COUNT(*) FROM events").fetchone()[0] == 0


@pytest.mark.parametrize("how", ["create_campaign", "submit_campaign"])
async def test_a_campaign_that_cannot_be_written_whole_leaves_nothing(
        tmp_path: Path, how: str) -> None:
    Store.open(tmp_path).close()
    size = (tmp_path / DB_FILENAME).stat().st_size
    # Room for a few dozen trials, not for 1000: the write fails part-way, as on a full disk.
    async with bench(tmp_path, max_db_bytes=size + 48 * 1024) as b:
        with pytest.raises(StoreError, match="full"):
            if how == "create_campaign":
                await b.manager.create_campaign(BIG)
            else:
                b.manager.submit_campaign(BIG)
        _nothing_stored(b.store)
        # The store is fine: a campaign that fits is created whole.
        small = CampaignSpec(label="small", sections=[1, 2], repeats=1)
        view = await b.manager.create_campaign(small)
        assert [t.campaign_pos for t in b.store.trials(campaign_id=view.id)] == [0, 1]
        b.manager.abort_campaign(view.id)


async def test_the_answer_is_the_campaign_as_stored(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        view = await b.manager.create_campaign(BIG)
        stored = b.manager.campaign_status(view.id)
        assert view.label == "big" and view.spec == BIG.model_dump(mode="json")
        assert len(view.trials) == 1000  # (the first may have started since: its rows move)
        assert (view.progress.trials_total, view.progress.total) == (
            stored.progress.trials_total, stored.progress.total)
        assert [t.id for t in view.trials] == [t.id for t in stored.trials]
        assert [t.label for t in view.trials[:3]] == ["big d10 r1", "big d11 r1", "big d12 r1"]
        trials = b.store.trials(campaign_id=view.id)
        assert [t.campaign_pos for t in trials] == list(range(1000))
        assert [t.spec["depth_mm"] for t in trials[:51]] == [*BIG.depths, BIG.depths[0]]
        assert [t.label for t in trials] == [t.label for t in BIG.trial_specs()]
        with contextlib.closing(b.store.reader()) as conn:
            created = conn.execute("SELECT COUNT(*) FROM events WHERE kind = 'created' AND "
                                   "campaign_id = ?", (view.id,)).fetchone()[0]
        assert created == 1001  # the campaign's and each trial's
        b.manager.abort_campaign(view.id)


async def _create_with_latch(b: Bench, *, before_write: bool) -> CampaignView:
    """Create :data:`BIG` with the e-stop engaging on the loop while it is written: before the
    write begins (the latch's hold cannot see the campaign yet) or once it is written."""
    loop = asyncio.get_running_loop()
    write = b.store.create_campaign_with_trials
    engaged = threading.Event()

    def engage() -> None:
        b.manager.estop.engage("rest", "pressed while the campaign was created")
        engaged.set()

    def latching_write(*args: Any, **kwargs: Any) -> tuple[int, list[int]]:
        if before_write:
            loop.call_soon_threadsafe(engage)
            assert engaged.wait(10)
        ids = write(*args, **kwargs)
        if not before_write:
            loop.call_soon_threadsafe(engage)
        return ids

    b.store.create_campaign_with_trials = latching_write  # type: ignore[method-assign]
    return await b.manager.create_campaign(BIG)


@pytest.mark.parametrize("before_write", [True, False], ids=["before-write", "after-write"])
async def test_an_estop_while_the_campaign_is_written_holds_it(
        tmp_path: Path, before_write: bool) -> None:
    async with bench(tmp_path) as b:
        view = await _create_with_latch(b, before_write=before_write)
        await asyncio.sleep(0.2)  # the queue had its chance to start something
        held = b.manager.campaign_status(view.id)
        assert held.state == "paused", held.reason
        assert "held by the e-stop" in held.reason
        assert b.manager.status() is None  # no trial of it runs
        assert len(b.store.trials(campaign_id=view.id)) == 1000


async def test_a_latched_estop_refuses_the_campaign_and_writes_nothing(tmp_path: Path) -> None:
    async with bench(tmp_path) as b:
        b.manager.estop.engage("rest", "latched before")
        with pytest.raises(EStopLatched):
            await b.manager.create_campaign(BIG)
        _nothing_stored(b.store)
