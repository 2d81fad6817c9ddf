"""The trial manager: the queue, the requests (pause, resume, abort), campaigns, the e-stop.

One manager per daemon. It owns the state transitions of trials and campaigns (checked against
:mod:`cdmsense.trials.states`), runs queued trials one after another with a
:class:`~cdmsense.trials.runner.TrialRunner`, and answers the REST layer.

It is also the one authority on who may move the rig: :meth:`TrialManager.manual` admits a
manual command only while no trial, queued trial or unfinished campaign owns the rig, and holds
the queue until the command is done (the check and the command are atomic with respect to the
queue). It watches the rig for e-stops and obeys the daemon's :class:`~cdmsense.estop.EStopLatch`:
when it engages, the running trial ends ``aborted`` (no homing), queued trials are held
(``paused``) and unfinished campaigns paused; nothing starts again until someone resumes it,
after a reset of the latch.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Iterator
from pathlib import Path

from typing_extensions import TypedDict

from cdmsense.clock import Clock
from cdmsense.estop import REASON_PREFIX, EStopLatch, LatchEvent
from cdmsense.rig.estop_watch import EStopWatch
from cdmsense.rig.reset_watch import ResetWatch
from cdmsense.store.db import Store
from cdmsense.store.errors import StoreError
from cdmsense.store.records import CampaignRecord, TrialRecord
from cdmsense.trials import campaign_policy
from cdmsense.trials.archive import write_archive
from cdmsense.trials.campaign_create import ExpandedCampaign, expand_campaign
from cdmsense.trials.identity import Identity, campaign_identity
from cdmsense.trials.ports import EventSink, GroundTruthSource, TrialRig
from cdmsense.trials.progress_feed import CampaignProgressFeed
from cdmsense.trials.reads import (
    WAITING_STATES,
    LiveSnapshot,
    campaign_view_of,
    live_facts,
    queue_of,
    read_campaign_view,
    statuses_of,
    stopped_by_estop,
)
from cdmsense.trials.runner import RunnerConfig, TrialControl, TrialRunner, UnrecordedEnd
from cdmsense.trials.spec import CampaignSpec, TrialSpec
from cdmsense.trials.states import (
    CAMPAIGN_TRANSITIONS,
    END_STATES,
    Event,
    InvalidTransition,
    TrialState,
    next_state,
)
from cdmsense.trials.unknown import UnknownCampaign, UnknownTrial
from cdmsense.trials.views import (
    CampaignView,
    LiveFacts,
    QueueEntry,
    TrialView,
    trial_view,
)

log = logging.getLogger(__name__)


class RigBusy(Exception):
    """A manual command while a trial or an unfinished campaign owns the rig (409)."""


class SlideRequired(Exception):
    """A trial at its own depth (``depth_mm``) on a rig without motorised racks (409)."""


class QueueCounts(TypedDict):
    """Trials waiting to run, and how many of them are held (each needs a resume)."""

    waiting: int
    held: int


class TrialManager:
    """Queue and control of trials and campaigns.

    Construct it with the store, the rig and (optionally) the camera and the hub; run
    :meth:`run` under the daemon's supervisor, or :meth:`start` / :meth:`stop` it. Stop it
    *before* the rig link so a running trial can still return its actuators to 0; it then ends
    ``interrupted`` and continues from its last row when resumed.
    """

    def __init__(
        self,
        store: Store,
        rig: TrialRig,
        *,
        camera: GroundTruthSource | None = None,
        hub: EventSink | None = None,
        config: RunnerConfig | None = None,
        clock: Clock | None = None,
        identity: Identity | None = None,
        estop: EStopLatch | None = None,
    ) -> None:
        self.store = store
        self.rig = rig
        self.hub = hub
        self.config = config or RunnerConfig()
        self.identity = identity
        self.estop = estop if estop is not None else EStopLatch()
        self._progress = CampaignProgressFeed(hub, store, self.campaign_status,
                                              lambda: self.runner.mean_step_s)
        self.runner = TrialRunner(store, rig, transition=self._transition, camera=camera,
                                  hub=hub, config=self.config, clock=clock,
                                  on_row=self._progress.on_row, estop=self.estop)
        self.estop.subscribe(self._on_estop)
        self._manual_in_flight = 0
        self._manual_commands: list[str] = []  # what holds the queue, for its waiting_for
        self._wake = asyncio.Event()
        self._creations: set[asyncio.Task[CampaignRecord]] = set()  # campaigns being written
        # Campaigns between their POST and their announcement (expanded and written in worker
        # threads): the rig is theirs already, no manual command is admitted meanwhile.
        self._campaigns_arriving = 0
        self._active: TrialControl | None = None
        self._worker: asyncio.Task[None] | None = None
        self._ended: dict[int, asyncio.Event] = {}
        self._campaign_ended: dict[int, asyncio.Event] = {}
        # Ends of trials the store could not write yet (a full disk): written as soon as it
        # can, shown by the status meanwhile; no other trial starts until they are written.
        self._unrecorded: dict[int, tuple[Event, str]] = {}

    # --- lifetime -----------------------------------------------------------------------------

    async def start(self) -> None:
        if self._worker is None or self._worker.done():
            self._worker = asyncio.create_task(self.run(), name="trial-manager")

    async def stop(self) -> None:
        """Interrupt the running trial (it returns its actuators to 0), then stop the queue."""
        if self._creations:  # a campaign being written: let it land whole (tens of ms)
            await asyncio.wait(set(self._creations), timeout=self.config.shutdown_timeout_s)
        worker, self._worker = self._worker, None
        if worker is None:
            return
        worker.cancel("trial manager stopping")
        with contextlib.suppress(asyncio.CancelledError):
            await worker

    async def run(self) -> None:
        """Watch the rig for e-stops and run queued trials one after another, until cancelled."""
        watch = EStopWatch(self.rig, self.estop)
        watch.attach()
        restarts = ResetWatch(self.rig, self.estop)  # a rig that restarted without its counts
        restarts.attach()
        try:
            await self._serve_queue()
        finally:
            restarts.detach()
            await watch.detach()

    async def _serve_queue(self) -> None:
        while True:
            try:
                if self._unrecorded and not self._record_unrecorded():
                    await asyncio.sleep(1.0)
                    continue
                trial = self._next_runnable()
                if trial is None:
                    self._wake.clear()
                    trial = self._next_runnable()
                    if trial is None:
                        await self._wake.wait()
                        continue
                await self._run_one(trial)
            except asyncio.CancelledError:
                raise
            except Exception:
                # A bug or a store fault must not stop the queue for good: log it, breathe, retry.
                log.exception("trial queue: unexpected error; retrying in 1 s")
                await asyncio.sleep(1.0)

    async def _run_one(self, trial: TrialRecord) -> None:
        if not self.store.ensure_reserve():
            log.warning("trial %d starts with no disk reserve: the data directory is full or "
                        "nearly so", trial.id)
        control = TrialControl(trial.id)
        task = asyncio.create_task(self.runner.run(trial, control), name=f"trial-{trial.id}")
        control.task = task
        self._active = control
        try:
            await asyncio.shield(task)
        except asyncio.CancelledError:
            # We are being stopped: interrupt the trial and let it clean up, bounded in time.
            control.cancel("interrupt", "the daemon stopped during the trial")
            _, pending = await asyncio.wait({task}, timeout=self.config.shutdown_timeout_s)
            if pending:
                log.error("trial %d did not stop within %.0f s", trial.id,
                          self.config.shutdown_timeout_s)
                task.cancel()
            raise
        except Exception as exc:
            # The runner never raises but for a store that cannot write the trial's end (or a
            # bug): keep the end, so the trial is not left "running" with no reason.
            if isinstance(exc, UnrecordedEnd):
                event, reason = exc.event, exc.reason
            else:
                event, reason = "fail", f"internal error: {exc!r}"
            log.error("trial %d: its end (%s: %s) could not be stored (%s); retrying every "
                      "second", trial.id, event, reason, exc.__cause__ or exc)
            self._unrecorded[trial.id] = (event, reason)
        finally:
            self._active = None

    def _record_unrecorded(self) -> bool:
        """Write the kept ends; ``True`` once none is left."""
        for trial_id, (event, reason) in list(self._unrecorded.items()):
            try:
                state = TrialState(self._trial(trial_id).state)
                if state not in END_STATES:
                    if state == TrialState.QUEUED:  # its start was never stored either
                        event, reason = "abort", f"could not start: {reason}"
                    self._transition(trial_id, event, reason)
                    log.info("trial %d: its end is stored now (%s: %s)", trial_id, event, reason)
            except (StoreError, UnknownTrial):
                continue
            del self._unrecorded[trial_id]
        return not self._unrecorded

    def _next_runnable(self) -> TrialRecord | None:
        """The trial to start now: none while the e-stop is latched or a manual command runs."""
        if self.estop.engaged or self._manual_in_flight:
            return None
        return self._first_queued()

    def _first_queued(self) -> TrialRecord | None:
        for trial in self.store.trials(states=[TrialState.QUEUED]):
            if trial.campaign_id is not None:
                campaign = self.store.campaign(trial.campaign_id)
                if campaign is not None and campaign.state == TrialState.PAUSED:
                    continue
            return trial
        return None

    # --- transitions --------------------------------------------------------------------------

    def _transition(self, trial_id: int, event: Event, reason: str, *,
                    campaign_follows: bool = True) -> TrialState:
        record = self._trial(trial_id)
        new = next_state(record.state, event, f"trial {trial_id}")
        self._progress.forget()  # campaign summaries are rebuilt after any state change
        self.store.set_trial_state(trial_id, new, reason, started=event == "start",
                                   ended=new in END_STATES)
        if self.hub is not None:
            self.hub.publish("trial.state", {
                "trial_id": trial_id, "state": new.value, "reason": reason, "event": event,
                "campaign_id": record.campaign_id})
        if new in END_STATES:
            ended = self._ended.pop(trial_id, None)
            if ended is not None:
                ended.set()
        if record.campaign_id is not None and campaign_follows:
            self._campaign_follows(record.campaign_id, trial_id, event, new, reason)
        if new in END_STATES or new == TrialState.QUEUED:
            self._wake.set()
        return new

    def _campaign_transition(self, campaign_id: int, event: Event, reason: str) -> TrialState:
        record = self._campaign(campaign_id)
        new = next_state(record.state, event, f"campaign {campaign_id}", CAMPAIGN_TRANSITIONS)
        self.store.set_campaign_state(campaign_id, new, reason, started=event == "start",
                                      ended=new in END_STATES)
        if self.hub is not None:
            self.hub.publish("campaign.state", {"campaign_id": campaign_id, "state": new.value,
                                                "reason": reason, "event": event})
        if new in END_STATES:
            ended = self._campaign_ended.pop(campaign_id, None)
            if ended is not None:
                ended.set()
        return new

    def _campaign_follows(self, campaign_id: int, trial_id: int, event: Event,
                          trial_state: TrialState, reason: str) -> None:
        """Apply the campaign policy's plan for what became of one of its trials."""
        campaign = self._campaign(campaign_id)
        last = trial_state == TrialState.COMPLETED and all(
            t.state == TrialState.COMPLETED or stopped_by_estop(t)
            for t in self.store.trials(campaign_id=campaign_id))
        became = campaign_policy.outcome(trial_state, event, last=last,
                                         estop=reason.startswith(REASON_PREFIX))
        if became is None:
            return
        todo = campaign_policy.plan(became, campaign.state)
        why = f"trial {trial_id} {trial_state.value}: {reason}"
        for campaign_event in todo.campaign:
            self._campaign_transition(campaign_id, campaign_event, {
                "start": "", "resume": "",
                "complete": f"all {len(self.store.trials(campaign_id=campaign_id))} trials "
                            "completed",
                "pause": f"held by the e-stop that stopped trial {trial_id}",
            }.get(campaign_event, why))
        if todo.record_identity:
            self._record_identity(campaign_id)
        if todo.queued_trials is not None:
            # The campaign's decision: these transitions do not come back to the campaign.
            for other in self.store.trials(campaign_id=campaign_id, states=[TrialState.QUEUED]):
                self._transition(other.id, todo.queued_trials,
                                 f"campaign {campaign_id} stopped: {why}",
                                 campaign_follows=False)
        if todo.rerun_trial:
            self._rerun(campaign_id, trial_id)
        if todo.publish_progress:
            self._progress.publish(campaign_id)

    def _rerun(self, campaign_id: int, trial_id: int) -> None:
        """The e-stop ended a campaign's trial: the campaign stays held and, when resumed, runs
        that trial again from its first row (as a new trial; the stopped one keeps its rows)."""
        stopped = self._trial(trial_id)
        spec = dict(stopped.spec)
        label = f"{stopped.label} (re-run of trial {trial_id}, stopped by the e-stop)"[:200]
        spec["label"] = label
        record = self.store.create_trial(
            spec, section=stopped.section, direction=stopped.direction, label=label,
            total_rows=stopped.total_rows, campaign_id=campaign_id,
            campaign_pos=stopped.campaign_pos)
        log.info("campaign %d: trial %d queued to re-run trial %d, which the e-stop stopped",
                 campaign_id, record.id, trial_id)
        self._publish_queued(record)

    # --- the e-stop and manual commands -------------------------------------------------------

    def _on_estop(self, event: LatchEvent) -> None:
        """The latch engaged: abort the running trial, hold the queue and the campaigns."""
        if event.kind != "engaged" or event.engagement is None:
            return
        why = f"{REASON_PREFIX} ({event.engagement.describe()})"
        # Campaigns first, so the trial the e-stop aborts finds its campaign held, not running.
        for campaign in self.store.campaigns():
            if campaign.state in (TrialState.QUEUED, TrialState.RUNNING):
                self._campaign_transition(campaign.id, "pause",
                                          f"held by the {why}: resume it to continue")
        for trial in self.store.trials(states=[TrialState.QUEUED]):
            if trial.campaign_id is None:
                self._transition(trial.id, "hold", f"held by the {why}: resume it to run it")
        control = self._active
        if control is not None:
            control.cancel("abort", f"{why} during {control.activity}")

    def rig_owner(self) -> str | None:
        """Who owns the rig now, in words (``None``: it is free for a manual command)."""
        control = self._active
        if control is not None:
            record = self.store.trial(control.trial_id)
            state = record.state if record is not None else "running"
            return f"trial {control.trial_id} is {state}"
        queued = None if self.estop.engaged else self._first_queued()
        if queued is not None:
            return f"trial {queued.id} is queued to start now"
        if self._campaigns_arriving and not self.estop.engaged:
            return "a campaign is being queued"
        for campaign in self.store.campaigns():
            if campaign.state == TrialState.RUNNING:
                return f"campaign {campaign.id} is running"
        return None

    @contextlib.contextmanager
    def manual(self, command: str) -> Iterator[None]:
        """Admit one manual command: refused (:class:`~cdmsense.estop.EStopLatched`) while the
        e-stop is latched, refused (:class:`RigBusy`) while a trial, a queued trial or a running
        campaign owns the rig; while it runs, no trial starts."""
        if command.split(" ", 1)[0] in ("MOVE", "SLIDE", "HOME", "ZERO"):
            self.estop.check(command)
        owner = self.rig_owner()
        if owner is not None:
            raise RigBusy(f"{command} refused: {owner}; abort it or wait until it ends (STOP is "
                          "always accepted)")
        self._manual_in_flight += 1
        self._manual_commands.append(command)
        try:
            yield
        finally:
            self._manual_in_flight -= 1
            self._manual_commands.remove(command)
            if not self._manual_in_flight:
                self._wake.set()

    def _record_identity(self, campaign_id: int) -> None:
        self.store.set_campaign_identity(campaign_id, campaign_identity(
            campaign_id, self.rig.hello, self.config, self.identity,
            self.store.latest_calibration("camera")))

    # --- lookups ------------------------------------------------------------------------------

    def _trial(self, trial_id: int) -> TrialRecord:
        record = self.store.trial(trial_id)
        if record is None:
            raise UnknownTrial(f"no trial {trial_id}")
        return record

    def _campaign(self, campaign_id: int) -> CampaignRecord:
        record = self.store.campaign(campaign_id)
        if record is None:
            raise UnknownCampaign(f"no campaign {campaign_id}")
        return record

    def _control_for(self, trial_id: int) -> TrialControl | None:
        control = self._active
        return control if control is not None and control.trial_id == trial_id else None

    # --- trials -------------------------------------------------------------------------------

    def submit(self, spec: TrialSpec) -> TrialRecord:
        """Queue a trial; it runs after every trial queued before it (not while latched)."""
        self.estop.check("trial start")
        if spec.depth_mm is not None:
            self._check_slide(f"depth_mm {spec.depth_mm:g} mm")
        record = self.store.create_trial(
            spec.model_dump(mode="json"), section=spec.section, direction=spec.direction,
            label=spec.label, total_rows=spec.total_rows)
        self._publish_queued(record)
        self._wake.set()
        return record

    def _check_slide(self, what: str) -> None:
        """Refuse a trial at its own depth when the connected rig cannot SLIDE (an unknown rig,
        not yet connected, is given the benefit: its runner fails the trial clearly then)."""
        hello = self.rig.hello
        if hello is not None and "slide" not in hello.caps:
            raise SlideRequired(f"{what}: a trial at its own depth needs motorised racks (the "
                                f"rig's slide capability); {hello.name} has none")

    def _publish_queued(self, record: TrialRecord) -> None:
        if self.hub is not None:
            self.hub.publish("trial.state", {
                "trial_id": record.id, "state": record.state, "reason": "", "event": "create",
                "campaign_id": record.campaign_id})

    def trial(self, trial_id: int) -> TrialRecord:
        return self._trial(trial_id)

    def trials(self) -> list[TrialRecord]:
        return self.store.trials()

    def pause(self, trial_id: int) -> TrialRecord:
        """Pause at the next step boundary (a paused trial stays paused: no error)."""
        record = self._trial(trial_id)
        state = TrialState(record.state)
        control = self._control_for(trial_id)
        if state in (TrialState.RUNNING, TrialState.PAUSED) and control is not None:
            control.request_pause()
            return self._trial(trial_id)
        raise InvalidTransition(f"trial {trial_id}", state, "pause")

    def resume(self, trial_id: int) -> TrialRecord:
        """Resume a paused trial, cancel a pending pause, release a held trial, or requeue an
        interrupted one (never while the e-stop is latched)."""
        record = self._trial(trial_id)
        state = TrialState(record.state)
        self.estop.check(f"resume trial {trial_id}")
        control = self._control_for(trial_id)
        if state in (TrialState.RUNNING, TrialState.PAUSED) and control is not None:
            control.request_resume()
        elif state == TrialState.PAUSED and record.started_at is None:
            if record.campaign_id is not None:
                raise InvalidTransition(
                    f"trial {trial_id} on its own (it belongs to campaign {record.campaign_id}: "
                    "resume the campaign)", state, "requeue")
            self._transition(trial_id, "requeue", "")
        elif state == TrialState.INTERRUPTED:
            if record.campaign_id is not None:
                raise InvalidTransition(
                    f"trial {trial_id} on its own (it belongs to campaign {record.campaign_id}: "
                    "resume the campaign)", state, "requeue")
            self._transition(trial_id, "requeue", "resumed: continues from its last row")
        else:
            raise InvalidTransition(f"trial {trial_id}", state, "resume")
        return self._trial(trial_id)

    def abort(self, trial_id: int, reason: str = "aborted by request") -> TrialRecord:
        """Abort now: the actuators go back to 0 and the trial ends ``aborted``."""
        record = self._trial(trial_id)
        state = TrialState(record.state)
        control = self._control_for(trial_id)
        if control is not None and state in (TrialState.RUNNING, TrialState.PAUSED):
            control.cancel("abort", reason)
        else:
            if record.started_at is None and state in (TrialState.QUEUED, TrialState.PAUSED) \
                    and reason == "aborted by request":
                reason = "removed from the queue by request"
            self._transition(trial_id, "abort", reason)
        return self._trial(trial_id)

    async def wait_trial(self, trial_id: int, timeout_s: float | None = None) -> TrialRecord:
        """Wait until the trial reaches an end state (completed, aborted, failed, interrupted)."""
        async with asyncio.timeout(timeout_s):
            while TrialState(self._trial(trial_id).state) not in END_STATES:
                event = self._ended.setdefault(trial_id, asyncio.Event())
                await event.wait()
        return self._trial(trial_id)

    def trial_status(self, trial_id: int) -> TrialView:
        """A trial's status; a waiting one also says where it stands in the queue and why."""
        return self.trial_statuses([self._trial(trial_id)])[0]

    def trial_statuses(self, records: list[TrialRecord]) -> list[TrialView]:
        """:meth:`trial_status` of each of ``records``, the queue read once for all of them
        (``GET /api/trials`` with a 1000-trial campaign queued: once, not once a trial)."""
        return statuses_of(self.live_snapshot(), records, self.queue)

    def live_snapshot(self) -> LiveSnapshot:
        """What the manager knows beyond the store, now: the views off the loop
        (:mod:`cdmsense.trials.reads`) are built from it."""
        control = self._active
        return LiveSnapshot(
            active=None if control is None else control.trial_id,
            pause_requested=bool(control and control.pause_requested),
            activity=None if control is None else control.activity,
            mean_step_s=self.runner.mean_step_s, unrecorded=dict(self._unrecorded),
            estop_latched=self.estop.engaged,
            manual=self._manual_commands[0] if self._manual_commands else None)

    def _live(self, record: TrialRecord) -> LiveFacts:
        """What the manager knows of a trial beyond its record."""
        return live_facts(self.live_snapshot(), record)

    def queue(self) -> list[QueueEntry]:
        """Every trial waiting to run, in the order they would run: queued ones first, then the
        held ones (paused before they started; each needs a resume), with why they wait."""
        return queue_of(self.live_snapshot(), self.store.campaigns(),
                        self.store.trials(states=WAITING_STATES))

    def queue_counts(self) -> QueueCounts:
        """How many trials :meth:`queue` lists, and how many of them are held, counted by the
        store (``/api/status`` asks often; a big queue is no reason to read every trial)."""
        active = self._active.trial_id if self._active is not None else None
        waiting, held = self.store.waiting_counts(except_id=active)
        return {"waiting": waiting, "held": held}

    def status(self) -> TrialView | None:
        """The running trial for ``/api/status`` (``None`` when idle)."""
        control = self._active
        if control is None:
            return None
        record = self.store.trial(control.trial_id)
        return None if record is None else trial_view(record, self._live(record))

    # --- campaigns ----------------------------------------------------------------------------

    def submit_campaign(self, spec: CampaignSpec) -> CampaignRecord:
        """Queue a campaign: all its trials are created now, queued in order, in one
        transaction (a failure leaves no part of it). Runs on the caller's thread: the daemon's
        API uses :meth:`create_campaign`, which keeps the heavy part off the event loop."""
        self.estop.check("campaign start")
        expanded = expand_campaign(spec)
        if expanded.needs_slide:
            self._check_slide(f"depths {spec.depths!r}")
        ids = self.store.create_campaign_with_trials(
            expanded.spec_json, label=expanded.label, trials=expanded.drafts)
        return self._campaign_queued(*ids)

    async def create_campaign(self, spec: CampaignSpec) -> CampaignView:
        """:meth:`submit_campaign` for the event loop, answering its :meth:`campaign_status`.

        The expansion, the one write transaction and the view of every trial run in worker
        threads (a 1000-trial campaign would otherwise hold the loop for half a second); the
        checks, the announcements and the wake-up stay on the loop. Once the write has begun it
        completes and is announced even if the caller is cancelled (a client gone away).
        """
        self.estop.check("campaign start")
        # A STOP (even one reset at once) while it is created off the loop must hold it.
        engagements = self.estop.engagements
        # Its write commits in a worker thread, at any instant of the loop's: a manual command
        # admitted meanwhile would run while the campaign is queued (issue 12, item 12).
        self._campaigns_arriving += 1
        try:
            expanded = await asyncio.to_thread(expand_campaign, spec)
            if expanded.needs_slide:
                self._check_slide(f"depths {spec.depths!r}")
            self.estop.check("campaign start")  # it may have latched while the spec expanded
            creation = asyncio.create_task(self._write_campaign(expanded, engagements),
                                           name="trials-create-campaign")
            self._creations.add(creation)
            creation.add_done_callback(self._creations.discard)
            creation.add_done_callback(self._campaign_arrived)
        except BaseException:
            self._campaigns_arriving -= 1
            raise
        record = await asyncio.shield(creation)
        return await asyncio.to_thread(self._campaign_view_read, record.id,
                                       self.runner.mean_step_s)

    def _campaign_arrived(self, _: asyncio.Task[CampaignRecord]) -> None:
        """Written and announced (or failed): the rig is the queue's again to judge."""
        self._campaigns_arriving -= 1

    async def _write_campaign(self, expanded: ExpandedCampaign, engagements: int
                              ) -> CampaignRecord:
        ids = await asyncio.to_thread(self.store.create_campaign_with_trials, expanded.spec_json,
                                      label=expanded.label, trials=expanded.drafts)
        return self._campaign_queued(*ids, engagements=engagements)

    def _campaign_queued(self, campaign_id: int, trial_ids: list[int], *,
                         engagements: int | None = None) -> CampaignRecord:
        """Announce a campaign just written (its trials queued), on the loop; a latch that
        engaged while it was written (since ``engagements``, even if reset since) holds it as
        the e-stop holds every queued campaign."""
        if self.hub is not None:
            for trial_id in trial_ids:
                self.hub.publish("trial.state", {
                    "trial_id": trial_id, "state": TrialState.QUEUED.value, "reason": "",
                    "event": "create", "campaign_id": campaign_id})
            self.hub.publish("campaign.state", {"campaign_id": campaign_id, "state": "queued",
                                                "reason": "", "event": "create"})
        engagement = (self.estop.engagement if engagements is None
                      else self.estop.engaged_since(engagements))
        # The latch's own hold (_on_estop) may have found the campaign already: pause it once.
        if engagement is not None and self._campaign(campaign_id).state == TrialState.QUEUED:
            why = f"{REASON_PREFIX} ({engagement.describe()})"
            self._campaign_transition(campaign_id, "pause",
                                      f"held by the {why}: resume it to continue")
        self._wake.set()
        return self._campaign(campaign_id)

    def campaign(self, campaign_id: int) -> CampaignRecord:
        return self._campaign(campaign_id)

    def campaigns(self) -> list[CampaignRecord]:
        return self.store.campaigns()

    def _active_campaign_trial(self, campaign_id: int) -> TrialControl | None:
        control = self._active
        if control is None:
            return None
        record = self.store.trial(control.trial_id)
        return control if record is not None and record.campaign_id == campaign_id else None

    def pause_campaign(self, campaign_id: int) -> CampaignRecord:
        """Pause the campaign's running trial at a step boundary; start no further trial."""
        record = self._campaign(campaign_id)
        if record.state == TrialState.PAUSED:
            return record
        self._campaign_transition(campaign_id, "pause", "paused by request")
        control = self._active_campaign_trial(campaign_id)
        if control is not None:
            control.request_pause()
        return self._campaign(campaign_id)

    def resume_campaign(self, campaign_id: int) -> CampaignRecord:
        """Resume a paused or held campaign, or requeue an interrupted one (not while latched)."""
        record = self._campaign(campaign_id)
        state = TrialState(record.state)
        self.estop.check(f"resume campaign {campaign_id}")
        if state == TrialState.PAUSED:
            # Paused before it ever started: it goes back to waiting for its turn.
            never_started = record.started_at is None
            self._campaign_transition(campaign_id, "requeue" if never_started else "resume", "")
            control = self._active_campaign_trial(campaign_id)
            if control is not None:
                control.request_resume()
        elif state == TrialState.INTERRUPTED:
            self._campaign_transition(campaign_id, "requeue", "resumed")
            for trial in self.store.trials(campaign_id=campaign_id,
                                           states=[TrialState.INTERRUPTED]):
                self._transition(trial.id, "requeue", "campaign resumed")
        elif state == TrialState.RUNNING:
            control = self._active_campaign_trial(campaign_id)
            if control is not None:
                control.request_resume()
        else:
            raise InvalidTransition(f"campaign {campaign_id}", state, "resume")
        self._wake.set()
        return self._campaign(campaign_id)

    def abort_campaign(self, campaign_id: int, reason: str = "aborted by request"
                       ) -> CampaignRecord:
        record = self._campaign(campaign_id)
        self._campaign_transition(campaign_id, "abort", reason)
        del record
        for trial in self.store.trials(campaign_id=campaign_id,
                                       states=[TrialState.QUEUED, TrialState.INTERRUPTED]):
            self._transition(trial.id, "abort", f"campaign {campaign_id} aborted")
        control = self._active_campaign_trial(campaign_id)
        if control is not None:
            control.cancel("abort", f"campaign {campaign_id} aborted: {reason}")
        return self._campaign(campaign_id)

    async def wait_campaign(self, campaign_id: int, timeout_s: float | None = None
                            ) -> CampaignRecord:
        async with asyncio.timeout(timeout_s):
            while TrialState(self._campaign(campaign_id).state) not in END_STATES:
                event = self._campaign_ended.setdefault(campaign_id, asyncio.Event())
                await event.wait()
            # The last trial's cleanup may still be running: wait for it too.
            control = self._active_campaign_trial(campaign_id)
            if control is not None and control.task is not None:
                await asyncio.wait({control.task})
        return self._campaign(campaign_id)

    def campaign_status(self, campaign_id: int) -> CampaignView:
        return self._campaign_view(campaign_id, self.runner.mean_step_s)

    def _campaign_view(self, campaign_id: int, mean_step_s: float | None) -> CampaignView:
        record = self._campaign(campaign_id)
        return _view_of(record, self.store.trials(campaign_id=campaign_id), mean_step_s)

    async def fetch_campaign_status(self, campaign_id: int) -> CampaignView:
        """:meth:`campaign_status` built in a worker thread on a connection of its own (a
        1000-trial campaign's view is tens of ms of reading; the dashboard polls it)."""
        return await asyncio.to_thread(self._campaign_view_read, campaign_id,
                                       self.runner.mean_step_s)

    async def fetch_campaign_statuses(self, campaign_ids: list[int]) -> list[CampaignView]:
        """:meth:`fetch_campaign_status` of each campaign, in one worker thread."""
        mean_step_s = self.runner.mean_step_s

        def read_all() -> list[CampaignView]:
            return [self._campaign_view_read(i, mean_step_s) for i in campaign_ids]

        return await asyncio.to_thread(read_all)

    def _campaign_view_read(self, campaign_id: int, mean_step_s: float | None) -> CampaignView:
        """:meth:`_campaign_view` in a worker thread, on a connection of its own: WAL lets it
        read beside the store's, so the loop's own store calls never wait for it."""
        with contextlib.closing(self.store.reader()) as conn:
            return read_campaign_view(conn, campaign_id, mean_step_s)

    async def archive(self, campaign_id: int, out: Path) -> Path:
        """Write the campaign's zip archive to ``out`` (in a thread); returns its path."""
        self._campaign(campaign_id)
        return await asyncio.to_thread(write_archive, self.store, campaign_id, out,
                                       created_at=time.time())


_view_of = campaign_view_of
