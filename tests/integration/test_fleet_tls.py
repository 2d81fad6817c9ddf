"""TLS when the URL says ``tls://``, and an nkey login: a real nats-server with a certificate
from a CA made here, and a daemon that must verify it; mutual TLS (``--nats-cert``/
``--nats-key``) against a server that verifies its clients."""

from __future__ import annotations

import asyncio
import json
import os
import ssl
import subprocess
from pathlib import Path
from typing import Any

import pytest

from support.daemon import wait_until
from support.lab import start_rig
from support.nats_server import running_nats

pytestmark = pytest.mark.slow


def make_ca_and_server_cert(folder: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for 127.0.0.1 signed by it (openssl, as an admin would)."""
    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)

    ca_key, ca, key, csr, cert = (folder / n for n in ("ca.key", "ca.pem", "server.key",
                                                        "server.csr", "server.pem"))
    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj",
            "/CN=cdmsense test CA", "-keyout", str(ca_key), "-out", str(ca))
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1",
            "-keyout", str(key), "-out", str(csr))
    ext = folder / "san.ext"
    ext.write_text("subjectAltName = IP:127.0.0.1\n")
    openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
            "-CAcreateserial", "-days", "2", "-extfile", str(ext), "-out", str(cert))
    return ca, cert, key


def make_user_nkey(folder: Path) -> tuple[str, Path]:
    import nkeys

    seed = nkeys.encode_seed(os.urandom(32), nkeys.PREFIX_BYTE_USER)
    public = nkeys.from_seed(bytearray(seed)).public_key.decode()
    path = folder / "rig.nk"
    path.write_bytes(seed + b"\n")
    path.chmod(0o600)
    return public, path


async def heartbeat_of(url: str, ca: Path, seed: Path, rig: str) -> dict[str, object] | None:
    context = ssl.create_default_context(cafile=str(ca))
    return await heartbeat_over(url, rig, tls=context, nkeys_seed=str(seed))


async def heartbeat_over(url: str, rig: str, **connect: Any) -> dict[str, object] | None:
    """The rig's heartbeat from the "rigs" key-value bucket, over a connection made with
    ``connect`` (None when the server refuses it or has none)."""
    import nats

    nc = await nats.connect(url, allow_reconnect=False, **connect)
    try:
        kv = await nc.jetstream().key_value("rigs")
        return json.loads((await kv.get(rig)).value)  # type: ignore[no-any-return]
    except Exception:
        return None
    finally:
        await nc.close()


def test_a_tls_server_is_verified_and_an_nkey_logs_in(tmp_path: Path) -> None:
    ca, cert, key = make_ca_and_server_cert(tmp_path)
    public, seed = make_user_nkey(tmp_path)
    config = (f"tls {{ cert_file: {str(cert)!r}, key_file: {str(key)!r} }}\n"
              f"authorization {{ users = [ {{ nkey: {public!r} }} ] }}\n")
    with running_nats(tmp_path / "nats", authorization=config) as server:
        url = server.url.replace("nats://", "tls://")
        good = start_rig(tmp_path / "good", url, "rig-tls", "--nats-ca", str(ca),
                         "--nats-nkey", str(seed))
        # Without the lab's CA the certificate cannot be verified: the daemon runs, says so
        # once, and never talks to that server.
        untrusted = start_rig(tmp_path / "untrusted", url, "rig-untrusted", "--nats-nkey",
                              str(seed))
        try:
            assert wait_until(lambda: asyncio.run(heartbeat_of(url, ca, seed, "rig-tls"))
                              is not None, 30, 0.3), good.log_text()
            assert wait_until(lambda: "unreachable" in untrusted.log_text(), 20, 0.2)
            with untrusted.client() as rest:
                assert rest.get("/api/health").status_code == 200
            assert asyncio.run(heartbeat_of(url, ca, seed, "rig-untrusted")) is None
            log = untrusted.log_text()
            assert log.count("unreachable") == 1 and "certificate" in log.lower(), log
            assert "NATS: connected" not in log
        finally:
            good.stop()
            untrusted.stop()


def make_client_cert(folder: Path, ca: Path) -> tuple[Path, Path]:
    """A client certificate signed by the test CA (for a server with ``verify: true``)."""
    key, csr, cert = folder / "client.key", folder / "client.csr", folder / "client.pem"
    for args in (["req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=rig-mtls", "-keyout",
                  str(key), "-out", str(csr)],
                 ["x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey",
                  str(folder / "ca.key"), "-CAcreateserial", "-days", "2", "-out", str(cert)]):
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)
    return cert, key


async def mtls_heartbeat_of(url: str, ca: Path, cert: Path, key: Path,
                            rig: str) -> dict[str, object] | None:
    context = ssl.create_default_context(cafile=str(ca))
    context.load_cert_chain(str(cert), str(key))
    return await heartbeat_over(url, rig, tls=context)


def test_mutual_tls_a_client_certificate_gets_in_and_none_is_refused(tmp_path: Path) -> None:
    ca, server_cert, server_key = make_ca_and_server_cert(tmp_path)
    cert, key = make_client_cert(tmp_path, ca)
    config = (f"tls {{ cert_file: {str(server_cert)!r}, key_file: {str(server_key)!r}, "
              f"ca_file: {str(ca)!r}, verify: true }}\n")
    with running_nats(tmp_path / "nats", authorization=config) as server:
        url = server.url.replace("nats://", "tls://")
        good = start_rig(tmp_path / "good", url, "rig-mtls", "--nats-ca", str(ca),
                         "--nats-cert", str(cert), "--nats-key", str(key))
        bare = start_rig(tmp_path / "bare", url, "rig-bare", "--nats-ca", str(ca))
        try:
            assert wait_until(lambda: asyncio.run(mtls_heartbeat_of(url, ca, cert, key,
                                                                    "rig-mtls"))
                              is not None, 30, 0.3), good.log_text()
            # Without a client certificate the server refuses it: it runs on, says so once.
            assert wait_until(lambda: "unreachable" in bare.log_text(), 20, 0.2), \
                bare.log_text()
            with bare.client() as rest:
                assert rest.get("/api/health").status_code == 200
            assert "NATS: connected" not in bare.log_text()
            assert bare.log_text().count("unreachable") == 1
            assert asyncio.run(mtls_heartbeat_of(url, ca, cert, key, "rig-bare")) is None
        finally:
            good.stop()
            bare.stop()
