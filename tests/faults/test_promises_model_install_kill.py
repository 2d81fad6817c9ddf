"""README: a model upload "is checked ... before it is installed"; a kill -9 in the middle of
that check leaves nothing half-made, and nothing behind.

The real daemon gets the shipped paper model (16.8 MB, its check takes a while) uploaded under
a new name and is killed (SIGKILL) the moment its staging folder appears in the data
directory's ``models/``. Restarted on the same directory, the registry lists the model whole
or not at all, and no staging folder is left: on 732e151 each killed upload left its
``models/.upload-*`` folder, with up to 80 MiB in it, for good.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from cdmsense.compose import build_services
from cdmsense.config import REPO_ROOT, Settings
from support.daemon import running_daemon, start_daemon, wait_until

SHIPPED = REPO_ROOT / "models"


def staging(models: Path) -> list[Path]:
    return sorted(models.glob(".upload-*")) if models.exists() else []


@pytest.mark.slow
def test_a_model_upload_killed_mid_check_leaves_no_half_model_and_no_staging_folder(
        tmp_path: Path) -> None:
    data = tmp_path / "data"
    models = data / "models"
    files = {"onnx": ("paper.onnx", (SHIPPED / "paper.onnx").read_bytes()),
             "sidecar": ("paper.json", (SHIPPED / "paper.json").read_bytes())}
    daemon = start_daemon(data, "--rig", "sim", "--camera", "none")
    try:
        def upload() -> None:
            try:
                with httpx.Client(base_url=daemon.base_url, timeout=30) as client:
                    client.post("/api/models", headers=daemon.auth, files=files,
                                data={"name": "killed"})
            except httpx.HTTPError:
                pass  # the daemon is killed under it

        sender = threading.Thread(target=upload)
        sender.start()
        assert wait_until(lambda: bool(staging(models)), 30, 0.001), "no staging folder seen"
        daemon.proc.send_signal(signal.SIGKILL)
        sender.join(30)
    finally:
        daemon.stop(timeout_s=5)
    assert staging(models), "killed before its staging folder was made: nothing to check"
    assert not (models / "killed.onnx").exists()

    with running_daemon(data, "--rig", "sim", "--camera", "none") as again, \
            again.client() as client:
        assert staging(models) == [], staging(models)
        listed = client.get("/api/models")
        assert listed.status_code == 200, listed.text
        names = {m["name"] for m in listed.json()["models"]}
        assert "killed" not in names, names
        assert "unfinished model upload" in again.log_text(), again.log_text()[-2000:]
        # The same upload, whole this time, installs and activates.
        done = client.post("/api/models", headers=again.auth, files=files,
                           data={"name": "killed", "activate": "true"}, timeout=60)
        assert done.status_code == 201, done.text
        assert client.get("/api/models").json()
        assert staging(models) == []



def test_a_half_written_archive_left_by_a_kill_is_removed_at_the_next_start(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """The same for a campaign archive killed mid-build: it is written as
    ``archives/.archive-*.zip`` and renamed into place only when whole, so such a file is
    never served, but on 732e151 it stayed for good (a campaign's archive: its recordings)."""
    archives = tmp_path / "archives"
    archives.mkdir()
    left = archives / ".archive-k1ll3d.zip"
    left.write_bytes(b"PK\x03\x04" + b"\0" * 4096)  # what mkstemp held when the kill came
    whole = archives / "campaign-1-0123456789abcdef0123.zip"
    whole.write_bytes(b"PK\x05\x06" + b"\0" * 18)
    settings = Settings(data_dir=tmp_path, token=SecretStr("archive-leftover-token-0123"),
                        rig="/nonexistent/tty", camera="none", web_dir=tmp_path / "web")
    services = build_services(settings)
    services.store.close()
    assert not left.exists() and whole.exists()
    assert "half-written archive" in caplog.text
