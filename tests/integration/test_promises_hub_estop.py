"""README "the e-stop ... is always accepted", from the lab's hub: `POST /api/rigs/{rig}/stop`
(no token, docs/fleet.md) latches the rig whatever its body, as the daemon's own STOP does.

On 732e151 the hub parsed the body as a JSON object before anything else: garbage, an array,
a form, plain text, non-UTF-8 bytes, 5000 levels of nesting or a 3 MB body was a 422 or a 413,
and the rig ran on. Now any body is a note at most (1 kB), ignored when it is not
``{"via": ...}`` — the answer says so — and the STOP goes through (200, or 429 when the rig's
STOPs over NATS come faster than one per 0.5 s: latched anyway).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import DaemonProcess, connected, wait_until
from support.lab import hub_rig, start_hub, start_rig
from support.nats_server import running_nats

pytestmark = pytest.mark.slow

JSON = {"content-type": "application/json"}
BODIES: list[tuple[str, dict[str, Any], bool]] = [  # (name, request, ignored)
    ("a note", {"json": {"via": "script"}}, False),
    ("none", {}, False),
    ("garbage", {"content": b"garbage", "headers": JSON}, True),
    ("an array", {"json": [1, 2]}, True),
    ("another schema", {"json": {"via": 5, "x": 1}}, True),
    ("not UTF-8", {"content": b'{"via": "\xff"}', "headers": JSON}, True),
    ("a form", {"content": b"via=x",
                "headers": {"content-type": "application/x-www-form-urlencoded"}}, True),
    ("deep", {"content": b"[" * 5000 + b"]" * 5000, "headers": JSON}, True),
    ("3 MB", {"content": b'{"via": "' + b"x" * 3_000_000 + b'"}', "headers": JSON}, True),
]


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DaemonProcess,
                                                                     DaemonProcess]]:
    root: Path = tmp_path_factory.mktemp("hub-estop")
    with running_nats(root / "nats") as server:
        hub = start_hub(root / "hub", server.url)
        try:
            rig = start_rig(root / "rig", server.url, "rig-1")
            try:
                yield hub, rig
            finally:
                rig.stop()
        finally:
            hub.stop()


def test_the_hubs_estop_latches_the_rig_whatever_its_body(
        lab: tuple[DaemonProcess, DaemonProcess]) -> None:
    hub, rig = lab
    with rig.client() as rest, httpx.Client(base_url=hub.base_url, timeout=20) as page:
        assert wait_until(lambda: connected(rest), 30)
        assert wait_until(lambda: (hub_rig(page, "rig-1") or {}).get("presence") == "live",
                          30, 0.1)
        for name, request, ignored in BODIES:
            reset = rest.post("/api/rig/reset", headers=rig.auth)
            assert reset.status_code == 200, reset.text
            assert rest.get("/api/status").json()["estop"]["latched"] is False
            answer = page.post("/api/rigs/rig-1/stop", **request)  # no token
            assert answer.status_code in (200, 429), (name, answer.status_code, answer.text)
            estop = rest.get("/api/status").json()["estop"]
            assert estop["latched"] is True and estop["source"] == "nats", (name, estop)
            if answer.status_code == 200:
                assert ("ignored" in answer.json()["detail"]) is ignored, (name, answer.text)
        assert "Traceback" not in hub.log_text()
