"""The API's big reads run off the event loop (the store's read pool): while one is under way
the daemon answers ``/api/status`` and takes the e-stop, and the read's answer is the one the
manager gives on the loop, from one snapshot of the store.

The list read is held, deterministically, in the middle of turning its rows into records (a
gate in the store's record builder, the same function before and after the read moved): where
the read runs on the loop, nothing else can be answered until the gate gives up (20 s), so the
status and the e-stop answer only after it; in the read pool they answer while it is held. The
e-stop meanwhile pauses the queued campaign (a write): the held read, one read transaction,
still answers the queue as it was when it began. Only the order of events is checked, never
how long anything took (bench/loop_lag.py has the figures).
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.encoders import jsonable_encoder
from pydantic import SecretStr

from cdmsense.api.app import create_app
from cdmsense.api.http_protocol import server_protocol
from cdmsense.compose import build_services
from cdmsense.config import Settings
from cdmsense.store import db
from cdmsense.trials import CampaignSpec
from support.server import serving

TOKEN = "reads-off-loop-token-0123456789"
GATE_GIVES_UP_S = 20.0


class Gate:
    """Holds the first caller of the wrapped function until released (or ``GATE_GIVES_UP_S``)."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.released = threading.Event()
        self.passed = threading.Event()  # the held caller went on (released, or gave up)
        self._armed = threading.Lock()

    def wrap(self, fn: Any) -> Any:
        def gated(*args: Any) -> Any:
            if self._armed.acquire(blocking=False):  # only the first caller waits
                self.entered.set()
                self.released.wait(GATE_GIVES_UP_S)
                self.passed.set()
            return fn(*args)
        return gated


async def test_status_and_the_estop_answer_while_a_big_list_read_is_held(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    services = build_services(settings)  # no lifespan: the queue stays put
    app = create_app(settings, services)
    try:
        services.trials.submit_campaign(CampaignSpec(
            label="big", depths=[10.0 + i for i in range(50)], repeats=20))
        # The manager's answer on the loop, before anything changes.
        on_loop = jsonable_encoder(services.trials.trial_statuses(services.store.trials()))
        assert len(on_loop) == 1000 and on_loop[0]["queue"]["position"] == 1
        gate = Gate()
        monkeypatch.setattr(db, "_trial_from", gate.wrap(db._trial_from))
        protocol = server_protocol(10.0, 10.0, None)
        async with serving(app, protocol) as port:
            base = f"http://127.0.0.1:{port}"
            async with httpx.AsyncClient(base_url=base, timeout=60) as reader, \
                    httpx.AsyncClient(base_url=base, timeout=60) as other:
                listing = asyncio.create_task(reader.get("/api/trials"))
                assert await asyncio.to_thread(gate.entered.wait, 30)
                status = await other.get("/api/status")
                stop = await other.post("/api/rig/stop")
                answered_while_held = not gate.passed.is_set()
                gate.released.set()
                listed = await listing
                after = (await other.get("/api/trials/queue")).json()
        assert answered_while_held, "status and e-stop waited for the list read"
        assert status.status_code == 200, status.text
        assert stop.status_code in (200, 503), stop.text  # no rig running: latched anyway
        assert services.estop.engaged
        assert listed.status_code == 200, listed.text
        # One snapshot: the queue as it was when the read began (positions 1..1000), though the
        # e-stop paused the campaign while the read was held (none of its trials runs next).
        assert listed.json() == on_loop
        assert len(after) == 1000 and all(entry["position"] is None for entry in after)
    finally:
        services.store.close()


async def test_a_read_beyond_the_bound_is_answered_503_and_the_daemon_goes_on(
        tmp_path: Path) -> None:
    from cdmsense.store.read_pool import ReadPool

    settings = Settings(data_dir=tmp_path, token=SecretStr(TOKEN), rig="sim", camera="none",
                        web_dir=tmp_path / "web")
    services = build_services(settings)
    app = create_app(settings, services)
    release = threading.Event()
    try:
        services.store.reads.close()  # the daemon's pool, made smaller: 1 thread, 1 waiting
        services.store.reads = ReadPool(services.store.reader, name="small", threads=1,
                                        waiting=1)
        held = [services.store.reads.submit(lambda conn: release.wait(30)) for _ in range(2)]
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://127.0.0.1") as client:
            busy = await client.get("/api/trials")
            status = await client.get("/api/status")
            release.set()
            assert all(await asyncio.gather(*(asyncio.wrap_future(f) for f in held)))
            after = await client.get("/api/trials")
        assert busy.status_code == 503 and busy.headers["retry-after"] == "1", busy.text
        assert "reads are under way" in busy.json()["detail"]
        assert status.status_code == 200  # not a read of the pool: answered meanwhile
        assert after.status_code == 200 and after.json() == []
    finally:
        release.set()
        services.store.close()
