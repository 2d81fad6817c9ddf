"""Campaign progress on the hub (``campaign.progress``, fanned out to ``/ws/events``): one
message per row a campaign's trial records, and one whenever the campaign policy says so.

A full campaign status costs ~2 ms on a 15-trial campaign, too much for every row. The feed
keeps, per running trial, a summary of its campaign (the progress without this trial's rows,
the rows left in the campaign when this trial had none), made at the trial's first row and
forgotten whenever any trial changes state (:meth:`CampaignProgressFeed.forget`, called by the
trial manager's transitions); a row then costs microseconds.
"""

from __future__ import annotations

from collections.abc import Callable

from cdmsense.store.db import Store
from cdmsense.store.records import TrialRow
from cdmsense.trials.ports import EventSink
from cdmsense.trials.states import FINAL_STATES, TrialState
from cdmsense.trials.views import CampaignView


class CampaignProgressFeed:
    """Publishes campaign progress to ``hub`` (nothing without one). ``status`` is the
    campaign's full status (the trial manager's ``campaign_status``), ``mean_step_s`` the
    runner's mean time per step so far (``None`` before the first step)."""

    def __init__(self, hub: EventSink | None, store: Store,
                 status: Callable[[int], CampaignView],
                 mean_step_s: Callable[[], float | None]) -> None:
        self._hub = hub
        self._store = store
        self._status = status
        self._mean_step_s = mean_step_s
        # per running trial: (campaign id, campaign progress without this trial's rows,
        # rows left in the campaign when this trial had none)
        self._summary: dict[int, tuple[int | None, dict[str, int], int]] = {}

    def forget(self) -> None:
        """A trial changed state: the summaries are made again at the next row."""
        self._summary.clear()

    def on_row(self, row: TrialRow, done: int) -> None:
        """The runner recorded ``row``, the ``done``-th of its trial: the campaign's progress,
        when the trial belongs to one."""
        if self._hub is None:
            return
        summary = self._summary.get(row.trial_id)
        if summary is None:
            record = self._store.trial(row.trial_id)
            if record is None or record.campaign_id is None:
                self._summary[row.trial_id] = (None, {}, 0)
                return
            view = self._status(record.campaign_id)
            others = [t for t in view.trials if t.id != row.trial_id]
            progress = view.progress.model_dump()
            progress["done"] -= record.done_rows
            remaining = sum(t.progress.total - t.progress.done for t in others
                            if TrialState(t.state) not in FINAL_STATES)
            summary = (record.campaign_id, progress, remaining + record.total_rows)
            self._summary[row.trial_id] = summary
        campaign_id, progress, remaining_at_zero = summary
        if campaign_id is None:
            return
        mean = self._mean_step_s()
        self._hub.publish("campaign.progress", {
            "campaign_id": campaign_id, **progress, "done": progress["done"] + done,
            "eta_s": None if mean is None else round(mean * (remaining_at_zero - done), 3),
            "current_trial": row.trial_id})

    def publish(self, campaign_id: int) -> None:
        """The campaign's progress from its full status (after a state change)."""
        if self._hub is not None:
            view = self._status(campaign_id)
            self._hub.publish("campaign.progress", {
                "campaign_id": campaign_id, **view.progress.model_dump(), "eta_s": view.eta_s,
                "current_trial": view.current_trial})
