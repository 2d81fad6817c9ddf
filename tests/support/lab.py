"""The lab in tests: daemons with ``--nats``, the hub as a process, and direct NATS reads."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx

from support.daemon import URL_RE, DaemonProcess, _pump, start_daemon

HUB_TOKEN = "hub-test-token-0123456789"
# A tiny campaign: one trial of 5 rows (0, 10, 20 bending, 10, 0 straightening), seconds long.
TINY = {"label": "tiny", "sections": [1], "repeats": 1, "direction": "positive",
        "max_steps": 20, "increment": 10, "settle_s": 0.05, "samples_per_step": 2,
        "frames_per_step": 0}
# Long enough to be stopped in the middle: one trial of 21 rows.
LONGER = {**TINY, "label": "longer", "max_steps": 100}


# A lab test starts several daemons at once on a shared 2-core machine: under a load of 15
# or more one has taken over 30 s to print its URL (nothing was wrong but the wait).
RIG_STARTUP_TIMEOUT_S = 90.0


def start_rig(data_dir: Path, nats_url: str, rig_id: str, *extra: str,
              env: dict[str, str] | None = None) -> DaemonProcess:
    return start_daemon(data_dir, "--rig", "sim", "--nats", nats_url, "--rig-id", rig_id,
                        "--nats-heartbeat-s", "0.5", *extra, env=env,
                        startup_timeout_s=RIG_STARTUP_TIMEOUT_S)


def start_hub(data_dir: Path, nats_url: str, *extra: str, env: dict[str, str] | None = None,
              startup_timeout_s: float = RIG_STARTUP_TIMEOUT_S) -> DaemonProcess:
    """``cdmsense hub --port 0`` as a user starts it; the returned object's ``token`` is the
    hub's."""
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("CDMSENSE_")}
    full_env.update(PYTHONUNBUFFERED="1", CDMSENSE_TOKEN=HUB_TOKEN, **(env or {}))
    cmd: Sequence[str] = [sys.executable, "-m", "cdmsense.cli", "hub", "--port", "0",
                          "--data-dir", str(data_dir), "--nats", nats_url, *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=full_env)
    output: list[str] = []
    pump = threading.Thread(target=_pump, args=(proc.stdout, output), daemon=True)
    pump.start()
    deadline = time.monotonic() + startup_timeout_s
    while time.monotonic() < deadline:
        for line in list(output):
            match = URL_RE.search(line)
            if match:
                return DaemonProcess(proc, match.group(1), match.group(3), data_dir, output,
                                     pump)
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait(5)
    raise RuntimeError("hub did not start:\n" + "".join(output))


def hub_rig(hub: httpx.Client, rig: str) -> dict[str, Any] | None:
    for item in hub.get("/api/rigs").json():
        if item["rig"] == rig:
            return item  # type: ignore[no-any-return]
    return None


async def _stream_events(url: str, **connect: Any) -> list[dict[str, Any]]:
    import nats
    from nats.js.api import DeliverPolicy

    nc = await nats.connect(url, **connect)
    try:
        js = nc.jetstream()
        info = await js.stream_info("CDM_EVENTS")
        total = info.state.messages
        sub = await js.subscribe("cdm.*.events.>", stream="CDM_EVENTS", ordered_consumer=True,
                                 deliver_policy=DeliverPolicy.ALL)
        out = []
        for _ in range(total):
            msg = await sub.next_msg(timeout=5)
            out.append(json.loads(msg.data))
        await sub.unsubscribe()
        return out
    finally:
        await nc.close()


def stream_events(url: str, **connect: Any) -> list[dict[str, Any]]:
    """Every event the ``CDM_EVENTS`` stream holds, in stream order."""
    return asyncio.run(_stream_events(url, **connect))


async def _objects(url: str) -> dict[str, Any]:
    import nats
    from nats.js.errors import NotFoundError

    nc = await nats.connect(url)
    try:
        try:
            store = await nc.jetstream().object_store("trials")
            infos = await store.list(ignore_deletes=True)
        except NotFoundError:  # no store yet (BucketNotFoundError), or nothing in it
            return {}
        return {i.name: i for i in infos}
    finally:
        await nc.close()


def objects(url: str) -> dict[str, Any]:
    """The ``trials`` object store's objects by name (their ObjectInfo)."""
    return asyncio.run(_objects(url))


async def _object_bytes(url: str, name: str) -> bytes:
    import nats

    nc = await nats.connect(url)
    try:
        store = await nc.jetstream().object_store("trials")
        result = await store.get(name)
        return bytes(result.data or b"")
    finally:
        await nc.close()


def object_bytes(url: str, name: str) -> bytes:
    return asyncio.run(_object_bytes(url, name))


async def _beat(url: str, rig: str) -> dict[str, Any] | None:
    import nats

    nc = await nats.connect(url)
    try:
        kv = await nc.jetstream().key_value("rigs")
        return json.loads((await kv.get(rig)).value)  # type: ignore[no-any-return]
    except Exception:  # no bucket yet, no key, a delete marker
        return None
    finally:
        await nc.close()


def rig_beat(url: str, rig: str) -> dict[str, Any] | None:
    """The rig's current value in the ``rigs`` bucket, or ``None``."""
    return asyncio.run(_beat(url, rig))
