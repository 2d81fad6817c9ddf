"""The model registry: list the models, upload one, serve its figures, switch the active one.

A model in the data directory's ``models/`` is used over a shipped one of the same name (its
entry lists the shipped file it ``shadows``); ``POST /api/models`` installs an upload there,
checked exactly as the estimator loads a model before it becomes visible.
"""

from __future__ import annotations

import asyncio
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException

from cdmsense.api.calibration import UploadSlots
from cdmsense.api.deps import ServicesDep, TokenDep
from cdmsense.estimator import FIGURES, ModelError, UnknownModel
from cdmsense.estimator.install import ModelExists, Upload, check_name, install_model
from cdmsense.service import Services

MAX_ONNX_BYTES = 64 * 1024 * 1024  # the paper's width-1024 network is 16.8 MB
MAX_SIDECAR_BYTES = 1024 * 1024
MAX_FIGURE_BYTES = 4 * 1024 * 1024
FILE_FIELDS = ("onnx", "sidecar", *FIGURES)
TEXT_FIELDS = ("name", "replace", "activate")
# Each upload is held in memory while it is checked (up to max_model_upload_bytes, 80 MiB):
# one at a time, so that parallel uploads cannot add up to gigabytes (a second gets 429).
MAX_CONCURRENT_MODEL_UPLOADS = 1


class ModelMetrics(BaseModel):
    """Test-set figures from the model's sidecar (held-out trials)."""

    mean_mm: list[float] | float | None = Field(None, description="mean joint error per joint")
    se_mm: list[float] | float | None = Field(None, description="standard error per joint")
    ci95_mm: list[list[float] | None] | None = Field(
        None, description="95 % interval of each joint's mean (mm), over the test trials; "
                          "null where a joint has too few test trials to resample")
    total_mean_mm: float | None = None
    total_se_mm: float | None = None
    total_ci95_mm: list[float] | None = Field(None, description="95 % interval, mm")
    r2: float | None = None
    n_trials: int | None = Field(None, description="test trials (never seen in training)")
    n_rows: int | None = None
    ci_method: str | None = Field(None, description="how the intervals were resampled")


class ModelLatency(BaseModel):
    calls: int
    p50: float | None = Field(description="µs")
    p99: float | None = Field(description="µs")
    max: float | None = Field(description="µs")


class ModelSummary(BaseModel):
    """One model of the registry: its sidecar summary and (once used) its latency."""

    name: str
    path: str
    ok: bool
    error: str | None = None
    variant: str | None = None
    outputs: Any = Field(None, description="the joints it answers for")
    width: int | None = None
    precision: str | None = None
    parameters: int | None = None
    onnx_bytes: int | None = None
    metrics: ModelMetrics | None = None
    dataset: dict[str, Any] | None = None
    software: Any = None
    created_at: str | None = None
    figures: list[str] = Field(
        default_factory=list,
        description="figures served at /api/models/{name}/figures/{figure}: fig6 training "
                    "curves, fig7 scans, fig8 shapes (PNG)")
    shadows: list[str] = Field(
        default_factory=list,
        description="files of the same name in later folders (the shipped models/) that this "
                    "one is used over")
    origin: Literal["user", "shipped", "file"] | None = Field(
        None, description="user: the data directory's models/ (used over a shipped model of "
                          "the same name); shipped: the package's models/; file: --model")
    active: bool = False
    latency_us: ModelLatency | None = None


class ModelList(BaseModel):
    active: str | None = Field(description="name of the model the estimator runs")
    estimator: dict[str, Any] = Field(description="latency (µs), budget and warnings")
    models: list[ModelSummary] = Field(
        description="every model found: sidecar summary, test metrics (mm), latency so far; "
                    "broken ones with ok=false and the error")


class Activated(BaseModel):
    active: str
    model: ModelSummary


class Uploaded(BaseModel):
    model: ModelSummary
    active: str | None = Field(description="the active model after the upload")
    replaced: bool = Field(description="a model of that name was in the data directory")


UPLOAD_SCHEMA: dict[str, Any] = {
    "requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["onnx", "sidecar"],
        "properties": {
            "onnx": {"type": "string", "format": "binary",
                     "description": f"the ONNX file (at most {MAX_ONNX_BYTES} bytes)"},
            "sidecar": {"type": "string", "format": "binary",
                        "description": "its cdmsense-model/1 JSON sidecar "
                                       f"(at most {MAX_SIDECAR_BYTES} bytes)"},
            **{fig: {"type": "string", "format": "binary",
                     "description": f"optional {fig} PNG (at most {MAX_FIGURE_BYTES} bytes)"}
               for fig in FIGURES},
            "name": {"type": "string", "description": "name to install it under; default: "
                                                      "the ONNX file's name without .onnx"},
            "replace": {"type": "boolean", "default": False,
                        "description": "replace a model of that name in the data directory"},
            "activate": {"type": "boolean", "default": False,
                         "description": "make it the active model once installed"},
        }}}}},
}


def _flag(value: str | None, field: str) -> bool:
    if value is None or value.lower() in ("", "0", "false", "off", "no"):
        return False
    if value.lower() in ("1", "true", "on", "yes"):
        return True
    raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                        f"{field}: {value[:20]!r} is not true or false")


async def _read_upload(request: Request) -> tuple[Upload, bool, bool]:
    try:
        form = await request.form(max_files=len(FILE_FIELDS), max_fields=len(TEXT_FIELDS),
                                  max_part_size=64 * 1024)
    except StarletteHTTPException as exc:  # the multipart parser's 400
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            f"malformed multipart body: {exc.detail}") from None
    try:
        files: dict[str, bytes] = {}
        texts: dict[str, str] = {}
        filename = None
        for key, value in form.multi_items():
            if key in FILE_FIELDS and isinstance(value, UploadFile):
                limit = {"onnx": MAX_ONNX_BYTES, "sidecar": MAX_SIDECAR_BYTES}.get(
                    key, MAX_FIGURE_BYTES)
                data = await value.read(limit + 1)
                if len(data) > limit:
                    raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE,
                                        f"{key}: over the limit of {limit} bytes")
                if key in files:
                    raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                                        f"{key}: sent twice")
                files[key] = data
                if key == "onnx":
                    filename = value.filename
            elif key in TEXT_FIELDS and isinstance(value, str):
                texts[key] = value
            else:
                raise HTTPException(
                    status.HTTP_422_UNPROCESSABLE_CONTENT,
                    f"form field {key[:40]!r}: expected the files {', '.join(FILE_FIELDS)} "
                    f"and the text fields {', '.join(TEXT_FIELDS)}")
    finally:
        await form.close()
    for needed in ("onnx", "sidecar"):
        if not files.get(needed):
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                                f"{needed}: missing (a model is an ONNX file and its sidecar)")
    name = texts.get("name") or (filename or "").rsplit("/", 1)[-1].removesuffix(".onnx")
    try:
        check_name(name)
    except ModelError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    upload = Upload(name=name, onnx=files["onnx"], sidecar=files["sidecar"],
                    figures={fig: files[fig] for fig in FIGURES if files.get(fig)})
    return upload, _flag(texts.get("replace"), "replace"), _flag(texts.get("activate"),
                                                                 "activate")


def router() -> APIRouter:
    api = APIRouter(prefix="/api/models", tags=["models"])
    installing = asyncio.Lock()
    receiving = UploadSlots(MAX_CONCURRENT_MODEL_UPLOADS)

    @api.get("", response_model=ModelList)
    async def list_models(services: ServicesDep) -> ModelList:
        """The registry: shipped models and those in the data directory, with their metrics."""
        est = services.estimator
        models = await asyncio.to_thread(est.models)
        return ModelList(active=est.active_name, estimator=est.status(),
                         models=[ModelSummary.model_validate(m) for m in models])

    @api.post("", response_model=Uploaded, status_code=status.HTTP_201_CREATED,
              dependencies=[TokenDep], openapi_extra=UPLOAD_SCHEMA,
              responses={401: {"description": "no access token"},
                         403: {"description": "wrong access token"},
                         409: {"description": "a model of that name is in the data directory "
                                              "(send replace=true)"},
                         413: {"description": "a file or the whole body over its limit"},
                         429: {"description": "another model upload is being received or "
                                              "checked; try again when it is done"},
                         422: {"description": "not a usable model: the message says what is "
                                              "wrong (sidecar, sha256, ONNX graph, I/O names "
                                              "or widths, a trial inference)"}})
    async def upload(request: Request, services: ServicesDep) -> Uploaded:
        """Install an ONNX model and its sidecar (and optional fig6..fig8 PNGs) in the data
        directory's models/, checked as the estimator loads models; it is used over a shipped
        model of the same name."""
        # Taken before the body is read: a second upload is refused, not buffered beside it.
        if not receiving.take():
            raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                                "another model upload is being received or checked; send this "
                                "one when it is done", headers={"Retry-After": "5"})
        try:
            return await _install(request, services)
        finally:
            receiving.give_back()

    async def _install(request: Request, services: Services) -> Uploaded:
        body, replace, activate = await _read_upload(request)
        est = services.estimator
        # One install at a time: two uploads of one name must not both find it free.
        async with installing:
            existed = (est.user_dir / f"{body.name}.onnx").exists()
            try:
                await asyncio.to_thread(install_model, body, est.user_dir, replace=replace)
            except ModelExists as exc:
                raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
            except ModelError as exc:
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
            if activate or (replace and est.active_name == body.name):
                # A replaced active model is reloaded: the registry never lists a file the
                # estimator does not run under that name.
                try:
                    await asyncio.to_thread(est.activate, body.name)
                except ModelError as exc:
                    raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        summaries = {m["name"]: m for m in await asyncio.to_thread(est.models)}
        return Uploaded(model=ModelSummary.model_validate(summaries[body.name]),
                        active=est.active_name, replaced=existed)

    @api.get("/{name}/figures/{figure}", response_class=FileResponse,
             responses={200: {"content": {"image/png": {}}},
                        404: {"description": "no such model, or it has no such figure"}})
    async def figure(name: str, figure: Literal["fig6", "fig7", "fig8"],
                     services: ServicesDep) -> FileResponse:
        """A model's figure beside its file: fig6 training curves, fig7 scans, fig8 shapes."""
        entries = await asyncio.to_thread(services.estimator.rescan)
        entry = entries.get(name)
        if entry is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no model named {name[:80]!r}")
        path = entry.figure_paths().get(figure)
        if path is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"model {name} has no {figure}")
        return FileResponse(path, media_type="image/png",
                            headers={"Cache-Control": "no-cache"})

    @api.post("/{name}/activate", response_model=Activated, dependencies=[TokenDep],
              responses={401: {"description": "no access token"},
                         403: {"description": "wrong access token"},
                         404: {"description": "no model of that name"},
                         409: {"description": "the model is broken or does not match its "
                                              "sidecar; the previous model stays active"}})
    async def activate(name: str, services: ServicesDep) -> Activated:
        """Make a model the active one; the stream switches between two estimates."""
        est = services.estimator
        try:
            # Building the session reads the file: off the loop. The swap itself is atomic.
            entry = await asyncio.to_thread(est.activate, name)
        except UnknownModel as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
        except ModelError as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        return Activated(active=entry.name, model=ModelSummary.model_validate(
            {**entry.summary(), "active": True, "origin": est.origin(entry.path)}))

    return api
