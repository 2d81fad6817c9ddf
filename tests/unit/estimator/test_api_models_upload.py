"""A user's model over a shipped one of the same name, POST /api/models (upload) and the
models' figures, on the daemon's own app and services (the rig an in-process twin)."""

from __future__ import annotations

import asyncio
import json
import stat
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import SecretStr

from cdmsense.api import models as models_api
from cdmsense.config import Settings
from support.onnx_models import ModelFactory, linear_onnx
from support.twin import Daemon, running_app

TOKEN = "models-upload-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
PNG = b"\x89PNG\r\n\x1a\n" + b"\0" * 64


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", models_dir=tmp_path / "shipped", rig="sim",
                    camera="none", token=SecretStr(TOKEN), web_dir=tmp_path / "web")


@pytest.fixture
async def daemon(settings: Settings, make_model: ModelFactory) -> AsyncIterator[Daemon]:
    make_model("fast", folder=settings.models_dir)
    (settings.models_dir / "fast.fig6.png").write_bytes(PNG)
    async with running_app(settings, connect=False) as d:
        yield d


def model_files(make_model: ModelFactory, folder: Path, name: str = "mine",
                scale: float = 3.0) -> tuple[bytes, bytes]:
    path = make_model(name, folder=folder, scale=scale)
    return path.read_bytes(), path.with_suffix(".json").read_bytes()


def form(onnx: bytes, sidecar: bytes, filename: str = "mine.onnx", **extra: Any) -> dict[str, Any]:
    files: dict[str, Any] = {"onnx": (filename, onnx, "application/octet-stream"),
                             "sidecar": ("mine.json", sidecar, "application/json")}
    for fig in ("fig6", "fig7", "fig8"):
        if fig in extra:
            files[fig] = (f"{fig}.png", extra.pop(fig), "image/png")
    return {"files": files, "data": {k: v if isinstance(v, str) else str(v).lower()
                                     for k, v in extra.items()}}


async def test_a_user_model_is_used_over_the_shipped_one_of_the_same_name(
        settings: Settings, make_model: ModelFactory, caplog: pytest.LogCaptureFixture) -> None:
    # The README's "cp fast.onnx fast.json <data dir>/models/": the daemon runs the user's,
    # at start-up (so also after a restart), and the listing says what it shadows.
    make_model("fast", folder=settings.models_dir, scale=1.0)
    make_model("fast", folder=settings.data_dir / "models", scale=2.0)
    async with running_app(settings, connect=False) as d:
        active = d.services.estimator.active_model
        assert active is not None and active.path.parent == settings.data_dir / "models"
        x = np.array([[100.0, 200.0, 0.0, 0.0]])
        assert d.services.estimator.active_model is not None
        assert active.predict(x)[0, 0] == pytest.approx(200.0)  # scale 2: the user's weights
        body = (await d.client.get("/api/models")).json()
        fast = next(m for m in body["models"] if m["name"] == "fast")
        assert fast["path"] == str(settings.data_dir / "models" / "fast.onnx")
        assert fast["shadows"] == [str(settings.models_dir / "fast.onnx")]
        # The README: "the log says so once, at WARNING" (not at every listing).
        await d.client.get("/api/models")
        said = [r for r in caplog.records if "using" in r.getMessage()
                and "fast" in r.getMessage() and "over" in r.getMessage()]
        assert [r.levelname for r in said] == ["WARNING"], [r.getMessage() for r in said]


async def test_upload_installs_checks_and_activates(daemon: Daemon, settings: Settings,
                                                   make_model: ModelFactory,
                                                   tmp_path: Path) -> None:
    onnx, sidecar = model_files(make_model, tmp_path / "build")
    client = daemon.client
    assert (await client.post("/api/models", **form(onnx, sidecar))).status_code == 401
    r = await client.post("/api/models", headers=AUTH,
                          **form(onnx, sidecar, fig6=PNG, fig8=PNG, activate=True))
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["active"] == "mine" and body["replaced"] is False
    assert body["model"]["figures"] == ["fig6", "fig8"]
    assert body["model"]["metrics"]["total_mean_mm"] == pytest.approx(0.1)
    installed = settings.data_dir / "models"
    for name in ("mine.onnx", "mine.json", "mine.fig6.png", "mine.fig8.png"):
        assert stat.S_IMODE((installed / name).stat().st_mode) == 0o644, name
    assert not list(installed.glob(".upload-*"))  # the staging folder is gone
    fig = await client.get("/api/models/mine/figures/fig8")
    assert fig.status_code == 200 and fig.headers["content-type"] == "image/png"
    assert fig.content == PNG
    assert (await client.get("/api/models/mine/figures/fig7")).status_code == 404
    assert (await client.get("/api/models/nope/figures/fig6")).status_code == 404
    assert (await client.get("/api/models/mine/figures/fig9")).status_code == 422
    # The same name again: refused unless replace is asked; replacing the active model
    # reloads it (the registry never lists a file the estimator does not run).
    again = await client.post("/api/models", headers=AUTH, **form(onnx, sidecar))
    assert again.status_code == 409 and "replace" in again.json()["detail"]
    onnx2, sidecar2 = model_files(make_model, tmp_path / "build2", scale=5.0)
    r = await client.post("/api/models", headers=AUTH,
                          **form(onnx2, sidecar2, replace=True))
    assert r.status_code == 201 and r.json()["replaced"] is True
    active = daemon.services.estimator.active_model
    assert active is not None and active.predict(np.array([[1.0, 1.0, 0, 0]]))[0, 0] == 5.0
    assert r.json()["model"]["figures"] == []  # the old figures were the old model's


async def test_a_shipped_figure_is_served(daemon: Daemon) -> None:
    r = await daemon.client.get("/api/models/fast/figures/fig6")
    assert r.status_code == 200 and r.content == PNG


@pytest.mark.parametrize(("case", "want", "words"), [
    ("sidecar-not-json", 422, "JSON"),
    ("sha256-mismatch", 422, "sha256"),
    ("not-onnx", 422, "ONNX Runtime"),
    ("wrong-io-name", 422, "inputs"),
    ("bad-name", 422, "model name"),
    ("no-sidecar", 422, "sidecar: missing"),
    ("figure-not-png", 422, "not a PNG"),
    ("unknown-field", 422, "form field"),
    ("bad-flag", 422, "true or false"),
])
async def test_a_bad_upload_is_refused_and_changes_nothing(
        daemon: Daemon, settings: Settings, make_model: ModelFactory, tmp_path: Path,
        case: str, want: int, words: str) -> None:
    onnx, sidecar = model_files(make_model, tmp_path / "build")
    meta = json.loads(sidecar)
    kwargs: dict[str, Any] = {}
    filename = "mine.onnx"
    if case == "sidecar-not-json":
        sidecar = b"{"
    elif case == "sha256-mismatch":
        onnx = linear_onnx(2, scale=9.0)
    elif case == "not-onnx":
        onnx = b"not an onnx file"
        meta.pop("onnx_sha256")
        sidecar = json.dumps(meta).encode()
    elif case == "wrong-io-name":
        onnx = linear_onnx(2, input_name="other")
        meta.pop("onnx_sha256")
        sidecar = json.dumps(meta).encode()
    elif case == "bad-name":
        kwargs["name"] = "../evil"  # a file name's folders are dropped; a name is checked
    elif case == "figure-not-png":
        kwargs["fig6"] = b"GIF89a"
    elif case == "bad-flag":
        kwargs["replace"] = "maybe"
    request = form(onnx, sidecar, filename, **kwargs)
    if case == "no-sidecar":
        del request["files"]["sidecar"]
    if case == "unknown-field":
        request["data"]["colour"] = "red"
    r = await daemon.client.post("/api/models", headers=AUTH, **request)
    assert r.status_code == want, r.text
    assert words in r.json()["detail"], r.json()
    folder = settings.data_dir / "models"
    assert not folder.exists() or not [p.name for p in folder.iterdir()]
    assert daemon.services.estimator.active_name == "fast"


async def test_upload_limits_answer_413(daemon: Daemon, make_model: ModelFactory,
                                        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    onnx, sidecar = model_files(make_model, tmp_path / "build")
    monkeypatch.setattr(models_api, "MAX_SIDECAR_BYTES", len(sidecar) - 1)
    r = await daemon.client.post("/api/models", headers=AUTH, **form(onnx, sidecar))
    assert r.status_code == 413 and "sidecar" in r.json()["detail"]


async def test_the_whole_upload_is_limited_before_it_is_parsed(
        settings: Settings, make_model: ModelFactory, tmp_path: Path) -> None:
    onnx, sidecar = model_files(make_model, tmp_path / "build")
    small = settings.model_copy(update={"max_model_upload_bytes": 1000})
    async with running_app(small, connect=False) as d:
        r = await d.client.post("/api/models", headers=AUTH, **form(onnx, sidecar))
        assert r.status_code == 413 and "1000 bytes" in r.json()["detail"]
        assert not (settings.data_dir / "models").exists()


async def test_a_foreign_origin_cannot_upload(daemon: Daemon, make_model: ModelFactory,
                                              tmp_path: Path) -> None:
    onnx, sidecar = model_files(make_model, tmp_path / "build")
    r = await daemon.client.post("/api/models", headers={**AUTH, "Origin": "http://evil.test"},
                                 **form(onnx, sidecar))
    assert r.status_code == 403 and "cross-origin" in r.json()["detail"]


def test_every_shipped_model_summary_fits_the_api_schema() -> None:
    # The paper model has one test trial per section: its per-joint intervals are null.
    from cdmsense.estimator import Estimator

    shipped = Settings().models_dir
    summaries = Estimator([shipped]).models()
    assert {m["name"] for m in summaries} >= {"paper", "fast", "full"}
    for m in summaries:
        view = models_api.ModelSummary.model_validate(m)
        assert view.origin == "user"  # the only folder given is the first one
        # Fig. 8 needs the paper's loop at all five sections among the test trials, which the
        # history model's mixed-pattern split need not hold.
        want = ["fig6", "fig7"] if view.name == "history" else ["fig6", "fig7", "fig8"]
        assert view.figures[:len(want)] == want, view.name
        assert view.metrics is not None and view.metrics.total_ci95_mm is not None
        assert view.dataset is not None and view.dataset.get("trials")


async def test_two_uploads_of_one_name_at_once_install_one(daemon: Daemon, make_model: ModelFactory,
                                                           tmp_path: Path) -> None:
    onnx, sidecar = model_files(make_model, tmp_path / "build")
    answers = await asyncio.gather(*(daemon.client.post("/api/models", headers=AUTH,
                                                        **form(onnx, sidecar))
                                     for _ in range(4)))
    # One is installed; each other one finds the name taken (409) or the upload slot busy
    # (429: one upload at a time, tests/faults/test_model_upload_concurrency.py).
    codes = sorted(a.status_code for a in answers)
    assert codes[0] == 201 and all(c in (409, 429) for c in codes[1:]), codes
