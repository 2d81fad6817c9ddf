"""``/ws/shape`` over the ASGI path (starlette's test client: no uvicorn transport to write to)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fastapi import FastAPI
from starlette.websockets import WebSocketDisconnect

from cdmsense.api import shape as shape_api
from cdmsense.bus import Broadcast, Subscription
from cdmsense.config import Settings
from cdmsense.protocol import Sample
from cdmsense.shape import ShapeStream
from cdmsense.shape.frame import websocket_text_frame

TOKEN = "unit-test-token-0123456789"


def TestClient(app: FastAPI) -> Any:
    """starlette's test client (the one ASGI client with WebSockets); its import warns that
    it wants ``httpx2``, which this suite does not install."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from starlette.testclient import TestClient as Client
    return Client(app)


class FakeRig:
    def __init__(self) -> None:
        self.samples: Broadcast[Sample] = Broadcast()

    def subscribe_samples(self, maxsize: int = 1024) -> Subscription[Sample]:
        return self.samples.subscribe(maxsize)


def app_with(tmp_path: Path, **services: object) -> tuple[FastAPI, FakeRig]:
    rig = FakeRig()
    app = FastAPI()
    app.state.services = SimpleNamespace(settings=Settings(data_dir=tmp_path), rig=rig,
                                         estimator=None, camera=None, **services)
    app.state.token = TOKEN
    app.include_router(shape_api.router())
    return app, rig


def test_frames_through_the_asgi_path_and_the_state_route(tmp_path: Path) -> None:
    app, rig = app_with(tmp_path)
    with TestClient(app) as client, client.websocket_connect("/ws/shape?queue=4") as ws:
        assert client.portal is not None
        for seq in range(3):
            client.portal.call(rig.samples.publish, Sample(seq, 0, 500.0, 510.0, 0, 0, 10, 0))
        frames = [json.loads(ws.receive_text()) for _ in range(3)]
        state = client.get("/api/shape").json()
    assert [f["seq"] for f in frames] == [0, 1, 2]
    assert frames[0]["type"] == "shape" and frames[0]["sample"]["ma"] == 10
    assert state["stream"]["frames"] == 3 and state["latest"]["seq"] == 2
    (only,) = state["clients"]
    assert only["queue"] == 4 and only["direct"] is False and only["sent"] == 3


def test_the_service_stream_is_used_when_there_is_one(tmp_path: Path) -> None:
    rig = FakeRig()
    stream = ShapeStream(rig, mm_per_count=0.02, section_depths_mm=(1, 2, 3, 4, 5))
    app, _ = app_with(tmp_path, shape=stream)
    with TestClient(app) as client:
        assert client.get("/api/shape").json()["stream"]["frames"] == 0
        assert app.state.shape.stream is stream


@pytest.mark.parametrize("query", ["?queue=0", "?queue=9", "?max_hz=0", "?max_hz=abc"])
def test_bad_query_is_refused(tmp_path: Path, query: str) -> None:
    app, _ = app_with(tmp_path)
    with (TestClient(app) as client, pytest.raises(WebSocketDisconnect),
          client.websocket_connect("/ws/shape" + query) as ws):
        ws.receive_text()


def test_foreign_origin_is_refused(tmp_path: Path) -> None:
    app, _ = app_with(tmp_path)
    evil = {"origin": "http://evil.example"}
    with (TestClient(app) as client, pytest.raises(WebSocketDisconnect) as refused,
          client.websocket_connect("/ws/shape", headers=evil) as ws):
        ws.receive_text()
    assert refused.value.code == 1008


@pytest.mark.parametrize("size", [0, 125, 126, 65535, 65536])
def test_websocket_text_frame_header(size: int) -> None:
    frame = websocket_text_frame(b"x" * size)
    assert frame[0] == 0x81
    if size < 126:
        assert frame[1] == size and len(frame) == 2 + size
    elif size < 65536:
        assert frame[1] == 126 and int.from_bytes(frame[2:4], "big") == size
    else:
        assert frame[1] == 127 and int.from_bytes(frame[2:10], "big") == size
