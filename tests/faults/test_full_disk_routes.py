"""Every route that writes, on a full disk: a clear 4xx/5xx naming the cause, never a 500.

The real daemon (``cdmsense serve`` on the twin with its camera) keeps its data directory on a
24 MB tmpfs only it sees (its own mount namespace, as in ``test_fault_disk.py``). One campaign
is run to the end first; then the disk is filled by a file written there, and each route that
writes something (the store, a model's files, an archive, the e-stop's saved latch) is asked
to. Afterwards the daemon still serves, the committed rows are unchanged, the e-stop latched
and reset as asked and its saved state said so each time (a restart is not a reset), and
once there is room again a trial runs.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import FAST_TWIN, SHORT_TRIAL, connected, rows_of, running_daemon, wait_until
from support.disk import fill
from support.private_disk import private_disk_or_skip, seen_by

pytestmark = pytest.mark.slow

MODELS = Path(__file__).resolve().parents[2] / "models"


def _campaign_state(client: httpx.Client, campaign_id: int) -> str:
    return str(client.get(f"/api/campaigns/{campaign_id}").json()["state"])


def _model_form(name: str) -> dict[str, Any]:
    onnx = (MODELS / "fast.onnx").read_bytes()
    sidecar = (MODELS / "fast.json").read_bytes()
    return {"files": {"onnx": ("fast.onnx", onnx, "application/octet-stream"),
                      "sidecar": ("fast.json", sidecar, "application/json")},
            "data": {"name": name}}


def test_every_writing_route_on_a_full_disk_names_the_cause_and_loses_nothing(
        tmp_path: Path) -> None:
    mount, wrapper = private_disk_or_skip(tmp_path)
    # A 10x twin (FAST_TWIN): the checks are answers and rows; its trials were most of the time.
    with running_daemon(mount / "data", "--rig", "sim", "--camera", "sim",
                        wrapper=wrapper, env=FAST_TWIN) as daemon, \
            httpx.Client(base_url=daemon.base_url, timeout=60.0) as client:
        auth = daemon.auth
        disk = seen_by(daemon.proc.pid, mount)
        assert wait_until(lambda: connected(client), 20)
        made = client.post("/api/campaigns", headers=auth, json={
            "label": "before the disk filled", "sections": [1], "repeats": 1,
            **SHORT_TRIAL})
        assert made.status_code == 201, made.text
        campaign_id = int(made.json()["id"])
        trial_id = int(made.json()["trials"][0]["id"])
        assert wait_until(lambda: _campaign_state(client, campaign_id) == "completed", 60, 0.05)
        rows_before = rows_of(client, trial_id)
        assert len(rows_before) == 21

        attacks: dict[str, Callable[[], httpx.Response]] = {
            "trial create": lambda: client.post("/api/trials", headers=auth,
                                                json={"section": 1, **SHORT_TRIAL}),
            "campaign create": lambda: client.post("/api/campaigns", headers=auth,
                                                   json={"sections": [1, 2], "repeats": 5}),
            "trial notes": lambda: client.patch(f"/api/trials/{trial_id}", headers=auth,
                                                json={"notes": "x" * 5000}),
            "campaign tags": lambda: client.patch(f"/api/campaigns/{campaign_id}",
                                                  headers=auth, json={"tags": ["full"]}),
            "model upload": lambda: client.post("/api/models", headers=auth,
                                                **_model_form("mine")),
            "model activate": lambda: client.post("/api/models/depth/activate", headers=auth),
            "camera calibration": lambda: client.post(
                "/api/calibration/camera/capture", headers=auth,
                json={"views": 3, "pattern": "9x6", "square_mm": 12.0, "interval_s": 0}),
            "archive": lambda: client.get(f"/api/campaigns/{campaign_id}/archive"),
            "csv export": lambda: client.get(f"/api/trials/{trial_id}/csv"),
            "parquet export": lambda: client.get(f"/api/trials/{trial_id}/parquet"),
            "e-stop": lambda: client.post("/api/rig/stop"),
            "e-stop saved": lambda: saved_latch(),
            "e-stop reset": lambda: client.post("/api/rig/reset", headers=auth),
        }
        latch_file = disk / "data" / "estop.json"
        saved: list[Any] = []

        def saved_latch() -> httpx.Response:
            # A restart is not a reset: the latch must be on disk, full as it is.
            saved.append(json.loads(latch_file.read_text())["engagement"])
            return client.get("/api/health")
        answers: dict[str, httpx.Response] = {}
        fillers: list[Path] = []
        try:
            for n, (what, attack) in enumerate(attacks.items()):
                # Full again before each: a refused write gives up the store's reserve.
                (disk / f"fill-{n}").mkdir()
                fillers.append(fill(disk / f"fill-{n}"))
                answers[what] = attack()
                assert client.get("/api/health").status_code == 200, f"after {what}"
        finally:
            for filler in fillers:
                filler.unlink()
        bad = {what: (r.status_code, r.text[:300]) for what, r in answers.items()
               if r.status_code >= 500 and r.status_code not in (503, 507)}
        assert not bad, bad
        for what, r in answers.items():
            if r.status_code >= 400:
                detail = r.json()["detail"]
                assert isinstance(detail, str) and detail, (what, r.text)
        # The writes that cannot be done without room say why.
        for what in ("trial create", "campaign create", "trial notes", "model upload",
                     "archive"):
            assert answers[what].status_code == 507, (what, answers[what].text)
            assert "full" in answers[what].json()["detail"], (what, answers[what].text)
        # The e-stop latched and was reset, whatever the disk: the latch lives in memory.
        assert answers["e-stop"].status_code == 200, answers["e-stop"].text
        assert answers["e-stop reset"].status_code == 200, answers["e-stop reset"].text
        assert client.get("/api/status").json()["estop"]["latched"] is False
        assert saved and saved[0] is not None and saved[0]["source"] == "rest", saved
        assert json.loads(latch_file.read_text())["engagement"] is None  # the reset, saved
        # Nothing committed was lost, nothing half-made stays.
        assert rows_of(client, trial_id) == rows_before
        assert [c["id"] for c in client.get("/api/campaigns").json()] == [campaign_id]
        listed = {m["name"] for m in client.get("/api/models").json()["models"]}
        assert "mine" not in listed
        leftovers = sorted(p.name for p in (disk / "data" / "models").glob("*")) \
            if (disk / "data" / "models").exists() else []
        assert not [n for n in leftovers if n.startswith(".upload-") or "mine" in n], leftovers
        # With room again, the daemon runs a trial without a restart.
        again = client.post("/api/trials", json={"section": 1, **SHORT_TRIAL}, headers=auth)
        assert again.status_code == 201, again.text
        assert wait_until(lambda: client.get(f"/api/trials/{again.json()['id']}").json()[
            "state"] == "completed", 60, 0.05)
