"""Calibration uploads against the real daemon (``--rig sim --camera sim``): a decompression
bomb of many small files, a large upload within the budget, and two uploads at once.

The bomb is the one an adversarial pass used: 60 PNGs of 5000x5000 px, each a 24 kB file of
one grey (a 1.5 MB request for 1.5 Gpx). Peak RSS is the kernel's high-water mark (VmHWM).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from support.daemon import DaemonProcess, running_daemon, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.serial]

URL = "/api/calibration/camera/upload"
GIB_KB = 1024 * 1024


def peak_rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError("no VmHWM")


def flat_png(width: int, height: int) -> bytes:
    ok, data = cv2.imencode(".png", np.full((height, width), 128, np.uint8),
                            [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    return bytes(data)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with running_daemon(tmp_path_factory.mktemp("upload"), "--rig", "sim",
                        "--camera", "sim") as d:
        with d.client() as client:
            assert wait_until(lambda: client.get("/api/status").json()["rig"]["connected"], 20)
        yield d


def files(blob: bytes, n: int) -> list[tuple[str, tuple[str, bytes, str]]]:
    return [("files", (f"bomb{i:02d}.png", blob, "image/png")) for i in range(n)]


def test_the_upload_bomb_is_refused_from_the_headers_and_rss_stays_below_1_gb(
        daemon: DaemonProcess) -> None:
    bomb = flat_png(5000, 5000)
    assert len(bomb) < 40_000
    before = peak_rss_kb(daemon.proc.pid)
    with httpx.Client(base_url=daemon.base_url, timeout=120) as client:
        started = time.monotonic()
        answer = client.post(URL, headers=daemon.auth, files=files(bomb, 60),
                             data={"square_mm": "5"})
        took_s = time.monotonic() - started
        assert answer.status_code == 413, answer.text
        assert "over the budget" in answer.json()["detail"]
        assert took_s < 10, took_s
        # Within the budget (3 x 25 Mpx): decoded, searched for a board, none found.
        within = client.post(URL, headers=daemon.auth, files=files(bomb, 3),
                             data={"square_mm": "5"})
        assert within.status_code == 422 and "board was found in 0 of 3" in within.text
        assert client.get("/api/health").json()["status"] == "ok"
        assert client.get("/api/calibration").json()["source"] == "nominal"
    peak = peak_rss_kb(daemon.proc.pid)
    print(f"peak RSS {before / 1024:.0f} MB before, {peak / 1024:.0f} MB after")
    assert peak < GIB_KB, f"peak RSS {peak / 1024:.0f} MB"


def test_a_second_upload_while_one_is_worked_on_is_429(daemon: DaemonProcess) -> None:
    image = flat_png(64, 48)
    boundary = "cdmsense-test-boundary"
    parts = b"".join(
        f"--{boundary}\r\nContent-Disposition: form-data; name=\"files\"; filename=\"p{i}.png\""
        f"\r\nContent-Type: image/png\r\n\r\n".encode() + image + b"\r\n" for i in range(3))
    parts += (f"--{boundary}\r\nContent-Disposition: form-data; name=\"square_mm\"\r\n\r\n5\r\n"
              f"--{boundary}--\r\n").encode()
    head = (f"POST {URL} HTTP/1.1\r\nHost: 127.0.0.1:{daemon.port}\r\nAuthorization: Bearer "
            f"{daemon.token}\r\nContent-Type: multipart/form-data; boundary={boundary}\r\n"
            f"Content-Length: {len(parts)}\r\nConnection: close\r\n\r\n").encode()
    with socket.create_connection(("127.0.0.1", daemon.port), timeout=30) as slow:
        slow.sendall(head + parts[: len(parts) // 2])  # the first upload, half sent
        time.sleep(0.5)
        with daemon.client() as client:
            second = client.post(URL, headers=daemon.auth,
                                 files=files(image, 3), data={"square_mm": "5"})
            assert second.status_code == 429, second.text
            assert second.headers["retry-after"] == "5"
        slow.sendall(parts[len(parts) // 2:])
        answer = b""
        while chunk := slow.recv(65536):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 422") and b"board was found in 0 of 3" in answer
    with daemon.client() as client:  # the slot is free again
        again = client.post(URL, headers=daemon.auth, files=files(image, 3),
                            data={"square_mm": "5"})
        assert again.status_code == 422, again.text
