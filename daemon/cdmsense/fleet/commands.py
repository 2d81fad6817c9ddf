"""Commands from the lab (``cdm.<rig>.cmd.<verb>``), answered as REST answers them.

Each command is the REST call it names in :data:`~cdmsense.fleet.wire.COMMANDS`: the body is
validated by the same pydantic models (:class:`~cdmsense.trials.TrialSpec`,
:class:`~cdmsense.trials.CampaignSpec`), the same :class:`~cdmsense.trials.TrialManager`
methods and the same e-stop latch do the work, and the reply carries the status code and
``detail`` text REST gives for it. Who may send which command is not decided here but by the
NATS server's subject permissions (docs/fleet.md), as the token decides it for REST.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Awaitable, Callable
from typing import Annotated, Any, Protocol, TypeVar

from fastapi.encoders import jsonable_encoder
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cdmsense.estop import EStopLatch, EStopLatched
from cdmsense.fleet.wire import COMMANDS, Reply, error_reply, ok_reply
from cdmsense.rig.errors import (
    CommandRejected,
    CommandTimeout,
    LinkDown,
    MotionInterrupted,
    RigError,
)
from cdmsense.trials import (
    CampaignSpec,
    InvalidTransition,
    TrialManager,
    TrialSpec,
    UnknownCampaign,
    UnknownTrial,
)

log = logging.getLogger(__name__)

# As REST's body limits (api/app.py): a few hundred bytes a command, 256 kB for a campaign.
BODY_BYTES = 64 * 1024
CAMPAIGN_BODY_BYTES = 256 * 1024
MAX_ERRORS_SHOWN = 32
# STOP needs only the viewer's permission, so it must not flood the serial link: it always
# latches, but goes to the rig again at most this often (REST limits it per client instead).
STOP_MIN_INTERVAL_S = 0.5
STOP_BODY_BYTES = 1024  # as REST: a bigger STOP body is not read, the STOP goes through

M = TypeVar("M", bound=BaseModel)

NO_TRIALS = "trials are not available: the daemon runs without a trial manager"


class StoppingRig(Protocol):
    async def stop(self) -> None: ...


class IdBody(BaseModel):
    """The trial or campaign a control command is for (REST has it in the path)."""

    model_config = ConfigDict(extra="forbid")

    id: Annotated[int, Field(ge=1, le=2**62, description="trial or campaign id")]


class StopBody(BaseModel):
    """Who pressed STOP, for the record (as REST's ``via``); what a sender says of itself."""

    model_config = ConfigDict(extra="forbid")

    by: Annotated[str, Field(max_length=200)] = ""
    via: Annotated[str, Field(max_length=64)] = "hub"


class ResetBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    by: Annotated[str, Field(max_length=200)] = ""


class CommandHandler:
    """Turn one command message into its reply; never raises (a bug is a 500 reply, logged)."""

    def __init__(self, rig_id: str, *, manager: TrialManager | None, latch: EStopLatch,
                 rig: StoppingRig, status: Callable[[], dict[str, Any]],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rig_id = rig_id
        self.manager = manager
        self.latch = latch
        self.rig = rig
        self.status = status
        self.clock = clock
        self.handled: dict[str, int] = {}
        self._last_stop_sent: float | None = None
        self._routes: dict[str, Callable[[bytes], Awaitable[Reply]]] = {
            "status": self._status, "estop": self._estop, "reset": self._reset,
            "trial_start": self._trial_start, "campaign_start": self._campaign_start,
            **{f"trial_{n}": self._trial_control(n) for n in ("pause", "resume", "abort")},
            **{f"campaign_{n}": self._campaign_control(n) for n in ("pause", "resume",
                                                                   "abort")},
        }
        assert set(self._routes) == set(COMMANDS), "every command of the wire has a route"

    async def handle(self, verb: str, payload: bytes) -> Reply:
        route = self._routes.get(verb)
        if route is None:
            return error_reply(404, f"no command {verb!r}; commands: {', '.join(COMMANDS)}")
        limit = CAMPAIGN_BODY_BYTES if verb == "campaign_start" else BODY_BYTES
        if len(payload) > limit and verb != "estop":  # no body keeps STOP from latching
            return error_reply(413, f"request body over the limit of {limit} bytes")
        self.handled[verb] = self.handled.get(verb, 0) + 1
        try:
            return await route(payload)
        except _Invalid as exc:
            return error_reply(422, exc.errors)
        except Exception:
            log.exception("NATS command %s on rig %s failed", verb, self.rig_id)
            return error_reply(500, f"internal error in command {verb}; see the daemon's log")

    # --- reads and the latch ------------------------------------------------------------------

    async def _status(self, payload: bytes) -> Reply:
        return ok_reply(self.status())

    async def _estop(self, payload: bytes) -> Reply:
        # The body is an optional note: whatever it holds (nothing, garbage, another schema,
        # too much), the e-stop goes through, and the answer says the body was ignored.
        note = ""
        try:
            body = (_parse(StopBody, payload, required=False) if len(payload) <= STOP_BODY_BYTES
                    else None) or StopBody()
            if len(payload) > STOP_BODY_BYTES:
                note = f" (its body was ignored: over {STOP_BODY_BYTES // 1024} kB)"
        except _Invalid:
            body = StopBody()
            note = ' (its body was ignored: expected nothing or {"by": ..., "via": ...})'
        by = f"nats:{body.by}" if body.by else "nats"
        self.latch.engage("nats", f"NATS cdm.{self.rig_id}.cmd.estop", by=by, via=body.via)
        now = self.clock()
        if self._last_stop_sent is not None and now - self._last_stop_sent < STOP_MIN_INTERVAL_S:
            self.latch.stop_requests["rate_limited"] += 1
            return error_reply(429, f"STOP rate limit for NATS: the e-stop is latched "
                                    f"({self.latch.refusal()}); this STOP was not sent to the "
                                    "rig again")
        self._last_stop_sent = now
        log.warning("E-STOP requested over NATS by %s (%s)", by, body.via)
        try:
            await self.rig.stop()
        except RigError as exc:
            if isinstance(exc, LinkDown):
                self.latch.stop_requests["link_down"] += 1
            return error_reply(rig_error_status(exc), "e-stop latched in the daemon, but STOP "
                                                      f"did not reach the rig: {exc}")
        self.latch.stop_requests["sent"] += 1
        return ok_reply({"ok": True, "command": "STOP", "done": None, "estop": self.latch.status(),
                         "detail": "both actuators stopped; latched until POST /api/rig/reset"
                         + note})

    async def _reset(self, payload: bytes) -> Reply:
        body = _parse(ResetBody, payload, required=False) or ResetBody()
        was = self.latch.reset(f"nats:{body.by}" if body.by else "nats")
        return ok_reply({"ok": True, "command": "RESET", "done": None,
                         "estop": self.latch.status(),
                         "detail": "e-stop reset: nothing moved; resume held trials to run them"
                         if was else "the e-stop was not latched"})

    # --- trials and campaigns -----------------------------------------------------------------

    async def _trial_start(self, payload: bytes) -> Reply:
        spec = _parse(TrialSpec, payload, required=True)
        assert spec is not None
        if self.manager is None:
            return error_reply(503, NO_TRIALS)
        try:
            record = self.manager.submit(spec)
        except EStopLatched as exc:
            return error_reply(409, str(exc))
        return ok_reply(self.manager.trial_status(record.id), 201)

    async def _campaign_start(self, payload: bytes) -> Reply:
        spec = _parse(CampaignSpec, payload, required=False) or CampaignSpec()
        if self.manager is None:
            return error_reply(503, NO_TRIALS)
        try:
            view = await self.manager.create_campaign(spec)  # off the loop, as the REST route
        except EStopLatched as exc:
            return error_reply(409, str(exc))
        return ok_reply(view, 201)

    def _trial_control(self, name: str) -> Callable[[bytes], Awaitable[Reply]]:
        async def act(payload: bytes) -> Reply:
            target = _parse(IdBody, payload, required=True)
            assert target is not None
            if self.manager is None:
                return error_reply(503, NO_TRIALS)
            try:
                getattr(self.manager, name)(target.id)
                return ok_reply(self.manager.trial_status(target.id))
            except UnknownTrial as exc:
                return error_reply(404, str(exc).strip("'\""))
            except (InvalidTransition, EStopLatched) as exc:
                return error_reply(409, str(exc))

        return act

    def _campaign_control(self, name: str) -> Callable[[bytes], Awaitable[Reply]]:
        async def act(payload: bytes) -> Reply:
            target = _parse(IdBody, payload, required=True)
            assert target is not None
            if self.manager is None:
                return error_reply(503, NO_TRIALS)
            try:
                getattr(self.manager, f"{name}_campaign")(target.id)
                return ok_reply(self.manager.campaign_status(target.id))
            except UnknownCampaign as exc:
                return error_reply(404, str(exc).strip("'\""))
            except (InvalidTransition, EStopLatched) as exc:
                return error_reply(409, str(exc))

        return act


def rig_error_status(exc: RigError) -> int:
    """The status REST answers a rig fault with (api/rig.py)."""
    if isinstance(exc, LinkDown):
        return 503
    if isinstance(exc, CommandRejected | MotionInterrupted):
        return 409
    if isinstance(exc, CommandTimeout):
        return 504
    return 502


class _Invalid(Exception):
    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__("invalid request")
        self.errors = errors


def _parse(model: type[M], payload: bytes, *, required: bool) -> M | None:
    """The body as ``model``, or :class:`_Invalid` with FastAPI's list of errors for it."""
    if not payload.strip():
        if required:
            raise _Invalid([{"type": "missing", "loc": ["body"], "msg": "Field required",
                             "input": None}])
        return None
    try:
        data = json.loads(payload)
    except (ValueError, RecursionError) as exc:
        position = getattr(exc, "pos", 0)
        raise _Invalid([{"type": "json_invalid", "loc": ["body", position],
                         "msg": "JSON decode error", "input": {},
                         "ctx": {"error": getattr(exc, "msg", str(exc))}}]) from None
    if data is None and not required:
        return None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = [{**e, "loc": ["body", *e["loc"]]} for e in exc.errors(include_url=False)]
        shown = json_safe(jsonable_encoder(json_safe(errors[:MAX_ERRORS_SHOWN])))
        if len(errors) > MAX_ERRORS_SHOWN:
            shown.append({"type": "too_many_errors", "loc": ["body"], "input": None,
                          "msg": f"and {len(errors) - MAX_ERRORS_SHOWN} more errors"})
        raise _Invalid(shown) from None


def json_safe(value: Any) -> Any:
    """``value`` with non-finite numbers as text and bytes decoded: always writable as JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, bytes):
        return value.decode("utf-8", "backslashreplace")
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
