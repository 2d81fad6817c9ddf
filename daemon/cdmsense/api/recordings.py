"""Recordings: a trial's MCAP file and Parquet tables; the replay's timeline controls."""

from __future__ import annotations

import asyncio
import pathlib
from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Path, Query, status
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.api.types import JsonBool, JsonFloat
from cdmsense.export.parquet import (
    ParquetUnavailable,
    parquet_bytes,
    rows_columns,
    samples_columns,
)
from cdmsense.recording.replay import ReplaySession
from cdmsense.service import Services
from cdmsense.store import read_rows
from cdmsense.store.db import read_trial
from cdmsense.trials.recording_files import trial_recording_path

TrialId = Annotated[int, Path(ge=1, le=2**62, description="trial id")]
PARQUET_TYPE = "application/vnd.apache.parquet"


class ReplayControl(BaseModel):
    """Any of: pause or play, jump to a position, change the speed."""

    model_config = ConfigDict(extra="forbid")

    paused: JsonBool | None = None
    position_s: Annotated[JsonFloat, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None, description="seconds from the recording's start")
    speed: Annotated[JsonFloat, Field(gt=0, le=100, allow_inf_nan=False)] | None = Field(
        None, description="playback speed, 1 = real time")


class ReplayStatus(BaseModel):
    """The replayed recording and where its playback is."""

    file: str
    samples: int
    images: int
    rows: int = Field(description="trial rows recorded in it")
    position_s: float
    duration_s: float
    speed: float
    paused: bool
    ended: bool


def _replay(services: Services) -> ReplaySession:
    if services.replay is None:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            "this daemon is not replaying a recording (start it with "
                            "--rig replay:FILE.mcap)")
    return services.replay


def _recording_of(services: Services, trial_id: int) -> pathlib.Path:
    path = trial_recording_path(services.settings.recordings_dir, trial_id)
    if not path.is_file():
        known = services.store.trial(trial_id) is not None
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            f"trial {trial_id} has no recording" if known
                            else f"no trial {trial_id}")
    return path


def _parquet(services: Services, trial_id: int, table: str) -> bytes:
    conn = services.store.reader()
    try:
        if read_trial(conn, trial_id) is None:
            raise LookupError(f"no trial {trial_id}")
        if table == "rows":
            columns = rows_columns(read_rows(conn, trial_id))
        else:
            path = trial_recording_path(services.settings.recordings_dir, trial_id)
            columns = samples_columns(path, services.settings.mm_per_count)
    finally:
        conn.close()
    return parquet_bytes(columns)


def router() -> APIRouter:
    api = APIRouter(tags=["recordings"])

    @api.get("/api/trials/{trial_id}/mcap", response_class=FileResponse,
             responses={200: {"content": {"application/octet-stream": {}},
                              "description": "the MCAP file"},
                        404: {"description": "no such trial, or it has no recording"}})
    async def trial_mcap(trial_id: TrialId, services: ServicesDep) -> FileResponse:
        """The trial's MCAP recording (samples, estimates, events, camera frames). While the
        trial runs the file is still being written: it reads up to its last whole chunk."""
        path = _recording_of(services, trial_id)
        return FileResponse(path, media_type="application/octet-stream",
                            filename=path.name)

    @api.get("/api/trials/{trial_id}/parquet", response_class=Response,
             responses={200: {"content": {PARQUET_TYPE: {}}, "description": "one table"},
                        404: {"description": "no such trial"},
                        503: {"description": "the parquet extra is not installed"}})
    async def trial_parquet(
        trial_id: TrialId, services: ServicesDep,
        table: Annotated[Literal["rows", "samples"], Query(
            description="rows: the averaged trial rows; samples: every serial sample")] = "rows",
    ) -> Response:
        """A trial's rows (or its raw samples) as one Parquet table (zstd)."""
        try:
            data = await asyncio.to_thread(_parquet, services, trial_id, table)
        except LookupError as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
        except ParquetUnavailable as exc:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
        name = f"trial-{trial_id:06d}-{table}.parquet"
        return Response(data, media_type=PARQUET_TYPE,
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})

    @api.get("/api/replay", responses={409: {"description": "not replaying"}})
    async def replay_status(services: ServicesDep) -> ReplayStatus:
        """The replay's file, position, duration (s), speed and whether it is paused."""
        return ReplayStatus.model_validate(_replay(services).status())

    @api.post("/api/replay", dependencies=[TokenDep],
              responses={409: {"description": "not replaying"},
                         422: {"description": "a position outside the recording"}})
    async def replay_control(body: ReplayControl, services: ServicesDep) -> ReplayStatus:
        """Pause, play, seek (``position_s``) or change the speed of the replay."""
        timeline = _replay(services).timeline
        if body.position_s is not None:
            try:
                timeline.seek(body.position_s)
            except ValueError as exc:
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(exc)) from None
        if body.speed is not None:
            timeline.set_speed(body.speed)
        if body.paused is True:
            timeline.pause()
        elif body.paused is False:
            timeline.resume()
        return ReplayStatus.model_validate(_replay(services).status())

    return api
