"""Manual control of the rig: move, e-stop and its reset, zero, sample rate, rack slide.

Every route needs the access token but ``POST /api/rig/stop``, the e-stop, which anyone the
daemon lets in at all may press (Host and Origin are still checked in front of it), limited per
client so that it cannot flood the serial link, and logged with the client's address.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Awaitable, Callable, Iterator
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cdmsense import geometry
from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.api.stop_limit import StopRateLimit
from cdmsense.api.types import JsonBool, JsonFloat, JsonInt
from cdmsense.estop import EStopLatched
from cdmsense.protocol import (
    MAX_RACK_COUNT,
    MAX_RATE_HZ,
    MAX_TARGET_STEPS,
    MIN_RACK_COUNT,
    MIN_RATE_HZ,
    MIN_TARGET_STEPS,
)
from cdmsense.rig.errors import (
    CommandRejected,
    CommandTimeout,
    DoneTimeout,
    LinkDown,
    MotionInterrupted,
    RigError,
)
from cdmsense.service import Services
from cdmsense.trials.manager import RigBusy

log = logging.getLogger(__name__)


class MoveRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    actuator: Literal["A", "B"] = Field(description="A bends positive, B negative")
    target: JsonInt = Field(ge=MIN_TARGET_STEPS, le=MAX_TARGET_STEPS,
                            description="absolute target, steps (0..1440)")
    wait: JsonBool = Field(False, description="answer only when the firmware reports DONE")
    timeout_s: JsonFloat = Field(30.0, gt=0, le=120, description="wait for DONE at most, s")


class SlideRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    side: Literal["L", "R", "B"]
    target: JsonInt = Field(ge=MIN_RACK_COUNT, le=MAX_RACK_COUNT,
                            description="absolute rack position, encoder counts (the wire bound "
                                        "±20000; the channel's ends stop a rack short of it)")
    wait: JsonBool = Field(False, description="answer only when the firmware reports DONE")
    # At most 25 s: a client's wait stays under the 30 s an HTTP client commonly allows; a longer
    # slide answers 202 and goes on (poll /api/status for the racks' counts).
    timeout_s: JsonFloat = Field(20.0, gt=0, le=25, description="wait for DONE at most, s")


class HomeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    side: Literal["L", "R", "B"] = Field("B", description="left, right or both racks")
    wait: JsonBool = Field(False, description="answer only when the firmware reports DONE")
    timeout_s: JsonFloat = Field(60.0, gt=0, le=300, description="wait for DONE at most, s")


class RateRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    hz: JsonInt = Field(ge=MIN_RATE_HZ, le=MAX_RATE_HZ, description="sample rate, Hz (1..500)")


class StopRequest(BaseModel):
    """Optional: what pressed the e-stop, for the record (the dashboard says which control)."""

    model_config = ConfigDict(extra="forbid")

    via: Literal["api", "dashboard-button", "dashboard-key"] = "api"


class RigGeometry(BaseModel):
    """The rig's dimensions (:mod:`cdmsense.geometry`), for drawing it."""

    cdm_length_mm: float = geometry.CDM_LENGTH_MM
    cdm_notches: int = geometry.CDM_NOTCHES
    cdm_outer_diameter_mm: float = geometry.CDM_OUTER_DIAMETER_MM
    cdm_inner_diameter_mm: float = geometry.CDM_INNER_DIAMETER_MM
    max_steps: int = Field(geometry.MAX_STEPS, description="tendon actuator range 0..this")
    section_depths_mm: tuple[float, ...] = Field(
        description="RFS insertion depth of sections 1..5 (this daemon's settings)")
    mm_per_count: float = Field(0.02, description="rack encoder scale, mm per count "
                                                  "(this daemon's settings)")


class CommandResult(BaseModel):
    ok: bool = True
    command: str
    done: bool | None = Field(None, description="for a move with `wait`: whether DONE came")
    detail: str = ""
    estop: dict[str, Any] | None = Field(
        None, description="for STOP and RESET: the latch's state afterwards (as in /api/status)")


def rig_error(exc: RigError) -> HTTPException:
    """A rig fault as an HTTP answer that says what went wrong."""
    if isinstance(exc, LinkDown):
        return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc))
    if isinstance(exc, CommandRejected):
        return HTTPException(status.HTTP_409_CONFLICT, str(exc))
    if isinstance(exc, CommandTimeout):
        return HTTPException(status.HTTP_504_GATEWAY_TIMEOUT, str(exc))
    if isinstance(exc, MotionInterrupted):
        return HTTPException(status.HTTP_409_CONFLICT, str(exc))
    return HTTPException(status.HTTP_502_BAD_GATEWAY, str(exc))


def client_of(request: Request) -> str:
    """The client's address as the server saw it (``host:port``)."""
    client = request.client
    return f"{client.host}:{client.port}" if client is not None else "unknown client"


@contextlib.contextmanager
def manual(services: Services, command: str) -> Iterator[None]:
    """Admit one manual command, or answer 409: the e-stop latched (MOVE, SLIDE, ZERO), or a
    trial, a queued trial or a running campaign owns the rig (every manual command). While it
    runs no trial starts: the trial manager decides both under one authority."""
    with contextlib.ExitStack() as admitted:
        scan = services.scan
        if scan is not None and scan.active and command.split(" ", 1)[0] in (
                "SLIDE", "HOME", "ZERO"):
            raise HTTPException(status.HTTP_409_CONFLICT, f"{command} refused: a scan owns the "
                                "racks; POST /api/scan/stop first (MOVE sets the bend under it)")
        try:
            admitted.enter_context(services.trials.manual(command))
        except (EStopLatched, RigBusy) as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        yield


async def _command(services: Services, command: str, send: Callable[[], Awaitable[None]],
                   *, response: Response | None = None, wait: bool = False) -> CommandResult:
    """Admit one manual command (:func:`manual`: 409 while latched, while a trial, a campaign or
    the scan mode owns the rig), then ``send()`` it to the rig, a fault the HTTP answer that
    says what went wrong (:func:`rig_error`). ``send`` is called only once admitted: a refused
    command is never sent, nor its coroutine made. A command that may wait for DONE (MOVE,
    SLIDE, HOME) passes its ``response``: DONE not in its time is 202 with ``done: false``, not
    a fault; after a ``wait`` the answer says ``done: true``."""
    with manual(services, command):
        try:
            await send()
        except DoneTimeout as exc:
            if response is None:
                raise rig_error(exc) from exc
            response.status_code = status.HTTP_202_ACCEPTED
            return CommandResult(command=command, done=False, detail=str(exc))
        except RigError as exc:
            raise rig_error(exc) from exc
    return CommandResult(command=command, done=True if wait else None)


RIG_ERRORS: dict[int | str, dict[str, str]] = {
    401: {"description": "no access token"},
    403: {"description": "wrong access token"},
    409: {"description": "the e-stop is latched, a trial owns the rig, the firmware refused "
                         "the command, or the motion was interrupted"},
    503: {"description": "the rig is not connected"},
    504: {"description": "no answer from the rig in time"},
}

STOP_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "latched, and the rig acknowledged STOP"},
    429: {"description": "this client sent STOPs faster than the limit: the e-stop is latched, "
                         "this STOP was not written to the rig again (see Retry-After)"},
    503: {"description": "latched in the daemon, but the rig is not connected: STOP could not "
                         "reach it (the firmware watchdog stops it 2 s after the host falls "
                         "silent)"},
    504: {"description": "latched in the daemon; the rig did not acknowledge STOP in time"},
}


def _stop_note(raw: bytes) -> tuple[str, str]:
    """``(via, note)`` from the e-stop's optional body; a body that is not a StopRequest is
    ignored (the note says so), never refused."""
    if not raw.strip():
        return "api", ""
    try:
        return StopRequest.model_validate_json(raw).via, ""
    except ValidationError:
        return "api", " (its body was ignored: expected nothing or {\"via\": ...})"


def router() -> APIRouter:
    api = APIRouter(prefix="/api/rig", tags=["rig"], responses=RIG_ERRORS)

    @api.get("/geometry", response_model=RigGeometry)
    async def rig_geometry(services: ServicesDep) -> RigGeometry:
        """The CDM's dimensions (mm), the actuators' range (steps), the sections' depths."""
        return RigGeometry(section_depths_mm=tuple(services.settings.section_depths_mm),
                           mm_per_count=services.settings.mm_per_count)
    limit = StopRateLimit()

    @api.post("/move", response_model=CommandResult, dependencies=[TokenDep],
              responses={202: {"model": CommandResult,
                               "description": "accepted, still moving when `timeout_s` ran out"}})
    async def move(body: MoveRequest, services: ServicesDep, response: Response) -> CommandResult:
        """Move one actuator to an absolute target in steps (bounded 0..1440).

        With `wait`, answers when the firmware reports DONE, or with 202 and `done: false` if
        the motion is still going after `timeout_s`. Refused (409) while the e-stop is latched
        and while a trial or a campaign owns the rig.
        """
        return await _command(
            services, f"MOVE {body.actuator} {body.target}",
            lambda: services.rig.move(body.actuator, body.target, wait=body.wait,
                                      timeout_s=body.timeout_s),
            response=response, wait=body.wait)

    @api.post("/stop", response_model=CommandResult, responses=STOP_RESPONSES,
              openapi_extra={"requestBody": {"required": False, "content": {
                  "application/json": {"schema": StopRequest.model_json_schema()}}}})
    async def stop(request: Request, services: ServicesDep, response: Response) -> CommandResult:
        """E-stop: stop both actuators now and latch the daemon in `estopped`. Needs no token.

        While latched, every motion command (MOVE, SLIDE, ZERO, trial and campaign start or
        resume) is refused with 409 until `POST /api/rig/reset`; the running trial ends
        `aborted`, queued trials and campaigns are held. Limited per client address (a burst of
        10, then 2 a second) so it cannot flood the serial link: over the limit the daemon
        still latches but answers 429 without writing STOP to the rig again.
        """
        client = client_of(request)
        host = request.client.host if request.client is not None else client
        # The body is an optional note: whatever it holds (nothing, garbage, another schema),
        # the e-stop goes through; a body the daemon could not read is said so in the answer.
        via, note = _stop_note(await request.body())
        if getattr(request.state, "estop_body_dropped", 0):
            note = " (its body was ignored: over 1 kB)"
        latch = services.estop
        latch.engage("dashboard" if via.startswith("dashboard") else "rest",
                      "POST /api/rig/stop", by=client, via=via if via != "api" else "")
        admission = limit.admit(host)
        if not admission.allowed:
            latch.stop_requests["rate_limited"] += 1
            if admission.refused == 1:
                log.warning("E-STOP from %s (%s): over the limit of %d a burst, %.0f/s; the latch "
                            "holds, further STOPs from it are not sent to the rig until %.1f s",
                            client, via, limit.burst, limit.per_s, admission.retry_after_s)
            raise HTTPException(
                status.HTTP_429_TOO_MANY_REQUESTS,
                f"STOP rate limit for {host}: the e-stop is latched ({latch.refusal()}); this "
                "STOP was not sent to the rig again",
                headers={"Retry-After": str(max(1, round(admission.retry_after_s + 0.5)))})
        log.warning("E-STOP requested by %s (%s)%s", client, via,
                    f"; {admission.refused} STOPs from it were rate-limited before"
                    if admission.refused else "")
        try:
            await services.rig.stop()
        except RigError as exc:
            if isinstance(exc, LinkDown):
                latch.stop_requests["link_down"] += 1
            error = rig_error(exc)
            raise HTTPException(error.status_code,
                                f"e-stop latched in the daemon, but STOP did not reach the rig: "
                                f"{exc}") from exc
        latch.stop_requests["sent"] += 1
        return CommandResult(command="STOP", estop=latch.status(),
                             detail="both actuators stopped; latched until POST /api/rig/reset"
                             + note)

    @api.post("/reset", response_model=CommandResult, dependencies=[TokenDep])
    async def reset(request: Request, services: ServicesDep) -> CommandResult:
        """Clear the e-stop latch. Moves nothing: trials and campaigns the e-stop held stay held
        until each is resumed, and the actuators stay where the e-stop stopped them."""
        latch = services.estop
        was = latch.reset(client_of(request))
        return CommandResult(command="RESET", estop=latch.status(),
                             detail="e-stop reset: nothing moved; resume held trials to run them"
                             if was else "the e-stop was not latched")

    @api.post("/zero", response_model=CommandResult, dependencies=[TokenDep])
    async def zero(services: ServicesDep) -> CommandResult:
        """Zero both encoders: the racks' current positions become 0 (E_L = E_R = 0 mm there).
        Refused while latched and while a trial or a campaign owns the rig."""
        return await _command(services, "ZERO", services.rig.zero)

    @api.post("/rate", response_model=CommandResult, dependencies=[TokenDep])
    async def rate(body: RateRequest, services: ServicesDep) -> CommandResult:
        """Set the firmware's sample rate in Hz (refused while a trial or a campaign runs)."""
        return await _command(services, f"RATE {body.hz}", lambda: services.rig.set_rate(body.hz))

    @api.post("/slide", response_model=CommandResult, dependencies=[TokenDep],
              responses={202: {"model": CommandResult,
                               "description": "accepted, still sliding when `timeout_s` ran out"}})
    async def slide(body: SlideRequest, services: ServicesDep,
                    response: Response) -> CommandResult:
        """Move the RFS rack(s) to an encoder count (firmware with the `slide` capability).
        With `wait`, answers when the firmware reports DONE, or with 202 and `done: false` if
        the racks are still going after `timeout_s` (a long slide is not a fault). Refused
        while latched and while a trial or a campaign owns the rig."""
        return await _command(
            services, f"SLIDE {body.side} {body.target}",
            lambda: services.rig.slide(body.side, body.target, wait=body.wait,
                                       timeout_s=body.timeout_s),
            response=response, wait=body.wait)

    @api.post("/home", response_model=CommandResult, dependencies=[TokenDep],
              responses={202: {"model": CommandResult,
                               "description": "accepted, still homing when `timeout_s` ran out"}})
    async def home(body: HomeRequest, services: ServicesDep,
                   response: Response) -> CommandResult:
        """Home the RFS rack(s) (firmware with the `home` capability): each drives back to its
        home switch at the retracted end stop, and that position becomes encoder count 0
        (E = 0 mm with the sensor tip at the CDM base). A motion command: refused (409) while
        the e-stop is latched and while a trial or a campaign owns the rig."""
        return await _command(
            services, f"HOME {body.side}",
            lambda: services.rig.home(body.side, wait=body.wait, timeout_s=body.timeout_s),
            response=response, wait=body.wait)

    return api
