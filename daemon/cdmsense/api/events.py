"""``/ws/events``: trial, campaign and rig events, pushed as JSON to every client."""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from cdmsense.api.wsauth import accept_checked


def router() -> APIRouter:
    api = APIRouter()

    @api.websocket("/ws/events")
    async def events(websocket: WebSocket) -> None:
        if not await accept_checked(websocket, need_token=False):
            return
        services = websocket.app.state.services
        with services.hub.subscribe(maxsize=512) as sub:
            receiver = asyncio.create_task(_drain_client(websocket))
            try:
                while not receiver.done():
                    getter = asyncio.create_task(sub.get())
                    done, _ = await asyncio.wait({getter, receiver},
                                                 return_when=asyncio.FIRST_COMPLETED)
                    if getter not in done:
                        getter.cancel()
                        break
                    await websocket.send_json(getter.result())
            except (WebSocketDisconnect, RuntimeError, ConnectionError):
                pass
            finally:
                receiver.cancel()
                with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect):
                    await receiver

    return api


async def _drain_client(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends, to notice when it goes away."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            await websocket.receive_text()
