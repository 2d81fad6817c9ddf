"""A ``.creds`` login (NATS JWT accounts): a real nats-server in operator mode, an account with
JetStream, users minted for it; the rig and the hub log in with their creds files."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.daemon import wait_until
from support.lab import TINY, hub_rig, start_hub, start_rig
from support.nats_jwt import Identity, JwtLab
from support.nats_server import running_nats

pytestmark = pytest.mark.slow


async def _beat(url: str, creds: Path, rig: str) -> dict[str, Any] | None:
    import nats

    nc = await nats.connect(url, user_credentials=str(creds), allow_reconnect=False)
    try:
        kv = await nc.jetstream().key_value("rigs")
        return json.loads((await kv.get(rig)).value)  # type: ignore[no-any-return]
    except Exception:  # no bucket yet, no key
        return None
    finally:
        await nc.close()


def beat(url: str, creds: Path, rig: str) -> dict[str, Any] | None:
    return asyncio.run(_beat(url, creds, rig))


def pull(url: str, creds: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cdmsense.cli", "pull", "--nats", url,
                           "--nats-creds", str(creds), "--out", str(out), "--rig", "rig-jwt",
                           *extra], capture_output=True, text=True, timeout=120)


def test_a_creds_file_logs_the_rig_and_the_hub_in_and_a_foreign_one_is_refused(
        tmp_path: Path) -> None:
    import nkeys

    jwts = JwtLab.new()
    rig_creds = jwts.creds(tmp_path, "rig-jwt")
    hub_creds = jwts.creds(tmp_path, "hub")
    reader = jwts.creds(tmp_path, "reader")
    # A user signed by an account the server's operator never signed: refused.
    foreign = jwts.creds(tmp_path, "stranger", signer=Identity.new(nkeys.PREFIX_BYTE_ACCOUNT))
    with running_nats(tmp_path / "nats", authorization=jwts.server_config()) as server:
        rig = start_rig(tmp_path / "rig", server.url, "rig-jwt", "--nats-creds", str(rig_creds))
        stranger = start_rig(tmp_path / "stranger", server.url, "rig-stranger",
                             "--nats-creds", str(foreign))
        hub = start_hub(tmp_path / "hub", server.url, "--nats-creds", str(hub_creds))
        try:
            assert wait_until(lambda: beat(server.url, reader, "rig-jwt") is not None, 30, 0.3), \
                rig.log_text()
            # The hub, on its own creds, sees the rig and runs a campaign on it through NATS.
            with httpx.Client(base_url=hub.base_url, timeout=20.0,
                              headers={"Authorization": f"Bearer {hub.token}"}) as client:
                assert wait_until(lambda: (hub_rig(client, "rig-jwt") or {}).get("presence")
                                  == "live", 30, 0.3), hub.log_text()
                started = client.post("/api/rigs/rig-jwt/campaigns", json=TINY)
                assert started.status_code == 201, started.text
                campaign = started.json()["id"]
                with rig.client() as rest:
                    assert wait_until(lambda: rest.get(f"/api/campaigns/{campaign}").json()[
                        "state"] == "completed", 60, 0.3), rig.log_text()
                    # Its archive reached the object store on the rig's creds, byte for byte.

                    def listed() -> list[dict[str, Any]]:
                        return [a for a in client.get("/api/archives").json()
                                if a["rig"] == "rig-jwt" and a["id"] == campaign]

                    assert wait_until(lambda: len(listed()) == 1, 30, 0.3), rig.log_text()
                    from_hub = client.get(f"/api/archives/{listed()[0]['name']}")
                    own = rest.get(f"/api/campaigns/{campaign}/archive")
                    assert from_hub.status_code == own.status_code == 200
                    assert from_hub.content == own.content
                    # `cdmsense pull` on its own creds fetches it for training, once.
                    out = tmp_path / "pulled"
                    first = pull(server.url, reader, out, "--csv")
                    assert first.returncode == 0, first.stderr
                    pulled = out / str(listed()[0]["name"])
                    assert pulled.read_bytes() == own.content
                    assert "1 archives, 1 fetched" in first.stderr, first.stderr
                    again = pull(server.url, reader, out, "--csv")
                    assert again.returncode == 0 and "1 archives, 0 fetched" in again.stderr
                    # Its trial's full-layout CSV, named across the lab (the rig runs without
                    # a camera here, so the rows have no labels to train on: rows only).
                    (csv,) = (out / "csv").glob("*.csv")
                    assert csv.name.startswith("rig-jwt_campaign")
                    assert len(csv.read_text().splitlines()) == 1 + 5
            # The stranger runs on without the lab, says once why, and never gets in.
            assert wait_until(lambda: "unreachable" in stranger.log_text(), 20, 0.2)
            with stranger.client() as rest:
                assert rest.get("/api/health").status_code == 200
            log = stranger.log_text()
            assert log.count("unreachable") == 1 and "authorization" in log.lower(), log
            assert "NATS: connected" not in log
            assert beat(server.url, reader, "rig-stranger") is None
        finally:
            hub.stop()
            stranger.stop()
            rig.stop()
