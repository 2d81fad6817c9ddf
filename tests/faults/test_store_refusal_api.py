"""A write the store refuses (a full disk, an I/O error) is answered with its cause, 507 or
503, never a bare 500; nothing of the refused campaign is stored and the daemon goes on."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pydantic import SecretStr

from cdmsense.config import Settings
from cdmsense.store import Store
from cdmsense.store.errors import StoreFull, StoreWriteError
from support.app_client import app_client

TOKEN = "store-refusal-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.mark.parametrize(("error", "status", "says"), [
    (StoreFull("database or disk is full"), 507, "the database or disk is full"),
    (StoreWriteError("disk I/O error"), 503, "disk I/O error"),
])
async def test_a_campaign_the_store_cannot_write_gets_its_cause_not_a_500(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: Exception, status: int,
        says: str) -> None:
    def refuse(self: Store, *args: Any, **kwargs: Any) -> Any:
        raise error

    monkeypatch.setattr(Store, "create_campaign_with_trials", refuse)
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="/nonexistent/tty",
                        camera="none", web_dir=tmp_path / "web")
    async with app_client(settings) as client:
        answer = await client.post("/api/campaigns", json={"sections": [1, 2], "repeats": 1},
                                   headers=AUTH)
        assert answer.status_code == status, answer.text
        detail = answer.json()["detail"]
        assert says in detail and str(tmp_path) in detail
        assert (await client.get("/api/campaigns", headers=AUTH)).json() == []
        assert (await client.get("/api/status", headers=AUTH)).status_code == 200
