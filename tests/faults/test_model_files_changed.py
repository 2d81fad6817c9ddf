"""Model files removed, swapped or damaged under the running daemon (``cdmsense serve``).

The full model's radii follow the reading with the depth model as its partner. The README
promises: a partner that is missing or not the file the radii were calibrated against gives
the fixed radii (logged), and a broken model is refused with the previous one kept active. A
partner's cost in ``/api/status`` (``intervals_p50_us``) is the active model's partner's.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import running_daemon, wait_until

pytestmark = pytest.mark.slow

SHIPPED = Path(__file__).resolve().parents[2] / "models"


def _copy(models: Path, *names: str) -> None:
    models.mkdir(parents=True, exist_ok=True)
    for name in names:
        for suffix in (".onnx", ".json"):
            shutil.copyfile(SHIPPED / f"{name}{suffix}", models / f"{name}{suffix}")


def _model(client: httpx.Client) -> dict[str, Any]:
    model: dict[str, Any] = client.get("/api/status").json()["model"]
    return model


def _intervals(client: httpx.Client) -> str | None:
    intervals: str | None = _model(client)["intervals"]
    return intervals


def test_a_partner_or_model_file_removed_or_swapped_while_running_is_never_a_500(
        tmp_path: Path) -> None:
    models = tmp_path / "models"
    _copy(models, "fast", "full", "depth")
    with running_daemon(tmp_path / "data", "--rig", "sim", "--camera", "none",
                        env={"CDMSENSE_MODELS_DIR": str(models)}) as daemon, \
            httpx.Client(base_url=daemon.base_url, timeout=30.0) as client:
        auth = daemon.auth

        def activate(name: str) -> httpx.Response:
            return client.post(f"/api/models/{name}/activate", headers=auth)

        # The partner's cost is the active model's: none once a model without one is active.
        # (The depth model answers at every depth, so the stream asks it on every sample.)
        assert activate("depth").status_code == 200
        assert wait_until(lambda: _model(client)["intervals_p50_us"] is not None, 20)
        assert activate("fast").status_code == 200
        fast = _model(client)
        assert fast["intervals"] == "fixed per joint" and fast["intervals_p50_us"] is None, fast
        assert fast["intervals_p99_us"] is None, fast
        assert activate("full").status_code == 200
        assert (_intervals(client) or "").startswith("per reading"), _intervals(client)

        # The partner's file swapped for another model's: not the calibrated one, fixed radii.
        shutil.copyfile(models / "fast.onnx", models / "depth.onnx")
        assert activate("fast").status_code == 200
        swapped = activate("full")
        assert swapped.status_code == 200, swapped.text
        assert _intervals(client) == "fixed per joint", _intervals(client)

        # The partner's file removed (its sidecar left): fixed radii, not a 500.
        (models / "depth.onnx").unlink()
        assert activate("fast").status_code == 200
        removed = activate("full")
        assert removed.status_code == 200, removed.text
        assert _intervals(client) == "fixed per joint", _intervals(client)

        # The active model's own file removed, then activated again: refused, the model in
        # memory stays active and the stream goes on.
        (models / "full.onnx").unlink()
        assert activate("fast").status_code == 200
        gone = activate("full")
        assert gone.status_code in (404, 409), gone.text
        assert "full" in gone.json()["detail"]
        assert client.get("/api/status").json()["model"]["active"] == "fast"
        # Damaged in place (truncated): refused by its sha256, "fast" still active.
        (models / "fast.onnx").write_bytes((SHIPPED / "fast.onnx").read_bytes()[:1000])
        assert activate("fast").status_code in (404, 409)
        assert client.get("/api/status").json()["model"]["active"] == "fast"
        listed = client.get("/api/models")
        assert listed.status_code == 200, listed.text
        assert client.get("/api/health").status_code == 200
        assert "Traceback" not in daemon.log_text(), daemon.log_text()[-3000:]
