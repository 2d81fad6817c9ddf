"""A campaign spec expanded into the trials it creates, ready to be written in one go.

Expanding a big campaign (50 depths x 20 repeats: 1000 :class:`TrialSpec` objects, each dumped
to JSON) takes tens of milliseconds of pure Python, so the daemon does it in a worker thread
(:meth:`cdmsense.trials.manager.TrialManager.create_campaign`); nothing here touches the loop,
the store or the rig.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cdmsense.store.records import TrialDraft
from cdmsense.trials.spec import CampaignSpec


@dataclass(frozen=True, slots=True)
class ExpandedCampaign:
    """The campaign's spec as stored, its trials in order, and whether any needs SLIDE."""

    spec_json: dict[str, Any]
    label: str
    drafts: list[TrialDraft]
    needs_slide: bool


def expand_campaign(spec: CampaignSpec) -> ExpandedCampaign:
    """Every trial of ``spec`` as it will be stored (``CampaignSpec.trial_specs``, once)."""
    trials = spec.trial_specs()
    drafts = [TrialDraft(spec=t.model_dump(mode="json"), section=t.section,
                         direction=t.direction, label=t.label, total_rows=t.total_rows)
              for t in trials]
    return ExpandedCampaign(spec_json=spec.model_dump(mode="json"), label=spec.label,
                            drafts=drafts,
                            needs_slide=any(t.depth_mm is not None for t in trials))
