"""Polling a running daemon's REST API from an async test."""

from __future__ import annotations

import asyncio
from typing import Any

import httpx


async def until(client: httpx.AsyncClient, path: str, predicate: Any, timeout_s: float = 60.0,
                interval_s: float = 0.02) -> Any:
    """``GET path`` until ``predicate`` holds of its JSON; that body. Fails (AssertionError,
    naming the path and the last body) after ``timeout_s``."""
    body: Any = None
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                body = (await client.get(path)).json()
                if predicate(body):
                    return body
                await asyncio.sleep(interval_s)
    except TimeoutError:
        raise AssertionError(f"GET {path}: not as wanted within {timeout_s} s; last {body}"
                             ) from None
