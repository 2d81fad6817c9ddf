"""Races against a campaign being created off the loop (``TrialManager.create_campaign``).

A 1000-trial campaign is expanded and written in worker threads, while the loop goes on
serving: an e-stop pressed and reset by the operator in that time must still hold the campaign
(the reset "moves nothing by itself"; the POST was made before the STOP, so the STOP is its
e-stop too). The e-stop is pressed and reset on the loop, from inside the worker thread's
step, so the interleaving is exact, not a matter of timing.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import cdmsense.trials.manager as manager_module
from cdmsense.trials import CampaignSpec
from support.twin import Bench, bench

BIG = CampaignSpec(label="big", depths=[10.0 + i for i in range(50)], repeats=20)


def _press_and_reset_on_the_loop(b: Bench, loop: asyncio.AbstractEventLoop) -> None:
    """From a worker thread: the e-stop pressed, then reset, on the loop; wait for both."""
    done = threading.Event()

    def press_and_reset() -> None:
        b.manager.estop.engage("rest", "pressed while the campaign was created", by="attacker")
        b.manager.estop.reset("operator")
        done.set()

    loop.call_soon_threadsafe(press_and_reset)
    assert done.wait(10)


def _during(step: Callable[..., Any], b: Bench, loop: asyncio.AbstractEventLoop
            ) -> Callable[..., Any]:
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        _press_and_reset_on_the_loop(b, loop)
        return step(*args, **kwargs)
    return wrapped


@pytest.mark.parametrize("phase", ["expanding", "writing"])
async def test_a_stop_and_reset_while_the_campaign_is_created_hold_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, phase: str) -> None:
    async with bench(tmp_path) as b:
        loop = asyncio.get_running_loop()
        if phase == "expanding":
            monkeypatch.setattr(manager_module, "expand_campaign",
                                _during(manager_module.expand_campaign, b, loop))
        else:
            monkeypatch.setattr(b.store, "create_campaign_with_trials",
                                _during(b.store.create_campaign_with_trials, b, loop))
        steps_before = b.twin.world.actuator_steps()
        view = await b.manager.create_campaign(BIG)
        assert not b.manager.estop.engaged  # the operator did reset it
        await asyncio.sleep(0.3)  # the queue had its chance to start something
        held = b.manager.campaign_status(view.id)
        assert held.state == "paused", (held.state, held.reason)
        assert "e-stop" in held.reason, held.reason
        assert b.manager.status() is None, "a trial of it started after the reset"
        assert b.twin.world.actuator_steps() == steps_before
        assert not b.twin.world.actuators_moving
        # Held, not lost: a resume runs it.
        b.manager.resume_campaign(view.id)
        assert b.manager.campaign_status(view.id).state == "queued"
        b.manager.abort_campaign(view.id)
