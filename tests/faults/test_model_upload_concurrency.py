"""Model uploads one at a time (issue 12: a limit on concurrent uploads), on the real daemon.

``POST /api/models`` holds each upload in memory while it checks it (up to
``max_model_upload_bytes``, 80 MiB), so parallel uploads used to add up without a bound: twenty
of them are gigabytes. A second upload while one is still arriving gets 429 with
``Retry-After``, before its body is read; the slot is free again once the first is answered.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from support.daemon import DaemonProcess, running_daemon

pytestmark = pytest.mark.slow

URL = "/api/models"


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with running_daemon(tmp_path_factory.mktemp("uploads"), "--rig", "sim",
                        "--camera", "none") as daemon:
        yield daemon


def small_model() -> dict[str, tuple[str, bytes, str]]:
    # Not a usable model: enough to be read and refused with 422 by the checks.
    return {"onnx": ("m.onnx", b"\x08\x07" * 64, "application/octet-stream"),
            "sidecar": ("m.json", b"{}", "application/json")}


def test_a_second_model_upload_while_one_arrives_is_429(daemon: DaemonProcess) -> None:
    boundary = "cdmsense-model-boundary"
    onnx = b"\x08\x07" * (2 * 1024 * 1024)  # 4 MiB, sent in two halves
    parts = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"onnx\"; "
             "filename=\"slow.onnx\"\r\nContent-Type: application/octet-stream\r\n\r\n"
             ).encode() + onnx + (
        f"\r\n--{boundary}\r\nContent-Disposition: form-data; name=\"sidecar\"; "
        f"filename=\"slow.json\"\r\nContent-Type: application/json\r\n\r\n{{}}\r\n"
        f"--{boundary}--\r\n").encode()
    head = (f"POST {URL} HTTP/1.1\r\nHost: 127.0.0.1:{daemon.port}\r\nAuthorization: Bearer "
            f"{daemon.token}\r\nContent-Type: multipart/form-data; boundary={boundary}\r\n"
            f"Content-Length: {len(parts)}\r\nConnection: close\r\n\r\n").encode()
    with socket.create_connection(("127.0.0.1", daemon.port), timeout=60) as slow:
        slow.sendall(head + parts[: len(parts) // 2])  # the first upload, half sent
        time.sleep(0.5)
        with daemon.client() as client:
            second = client.post(URL, headers=daemon.auth, files=small_model())
            assert second.status_code == 429, second.text
            assert second.headers["retry-after"] == "5"
            assert "another model upload" in second.json()["detail"]
        slow.sendall(parts[len(parts) // 2:])
        answer = b""
        while chunk := slow.recv(65536):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 422"), answer[:300]
    with daemon.client() as client:  # the slot is free again
        again = client.post(URL, headers=daemon.auth, files=small_model())
        assert again.status_code == 422, again.text
        assert client.get("/api/health").status_code == 200
