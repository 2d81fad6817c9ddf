"""Campaign progress per row (trials/progress_feed.py), on a real store."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cdmsense.store.db import Store
from cdmsense.trials.progress_feed import CampaignProgressFeed
from cdmsense.trials.views import CampaignView, campaign_view
from support.rows import make_row


class Hub:
    def __init__(self) -> None:
        self.messages: list[tuple[str, dict[str, Any]]] = []

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        self.messages.append((topic, payload))


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    s = Store(tmp_path / "cdmsense.sqlite")
    yield s
    s.close()


def test_rows_publish_from_one_summary_until_forgotten(store: Store) -> None:
    campaign = store.create_campaign({}, label="c")
    first, _ = (store.create_trial({}, section=1, direction="positive", label=f"t{k}",
                                   total_rows=10, campaign_id=campaign.id, campaign_pos=k)
                for k in range(2))
    lone = store.create_trial({}, section=1, direction="positive", label="lone", total_rows=4)
    statuses: list[int] = []

    def status(campaign_id: int) -> CampaignView:
        statuses.append(campaign_id)
        record = store.campaign(campaign_id)
        assert record is not None
        trials = store.trials(campaign_id=campaign_id)
        return campaign_view(record, trials, trials, None)

    hub = Hub()
    feed = CampaignProgressFeed(hub, store, status, lambda: 0.5)
    for done in (1, 2):
        feed.on_row(make_row(first.id, done - 1), done)
    feed.on_row(make_row(lone.id, 0), 1)  # no campaign: nothing published
    assert statuses == [campaign.id]  # one full status for both rows
    assert [(t, m["done"], m["total"], m["eta_s"], m["current_trial"]) for t, m in hub.messages] \
        == [("campaign.progress", 1, 20, 0.5 * 19, first.id),
            ("campaign.progress", 2, 20, 0.5 * 18, first.id)]
    feed.forget()
    feed.on_row(make_row(first.id, 2), 3)
    assert statuses == [campaign.id, campaign.id]
    feed.publish(campaign.id)
    assert hub.messages[-1][1]["done"] == 0  # the store's rows: none were written here


def test_no_hub_publishes_nothing(store: Store) -> None:
    def status(campaign_id: int) -> CampaignView:
        raise AssertionError("no status is read without a hub")

    feed = CampaignProgressFeed(None, store, status, lambda: None)
    feed.on_row(make_row(1, 0), 1)
    feed.publish(1)
