"""`WS /ws/reference?rate=R`: the reference stream, latest frame wins.

Each client asks for a rate (1 Hz to the loop rate; 100 Hz when it names none). The clients at
one rate share one sender (`server.stream.RateGroup`), paced on absolute deadlines: at each
deadline it reads the newest loop frame once, serialises it once, and starts its send to every
client whose previous send is done. A client that reads slowly (or not at all) is skipped, never
waited for: it delays no other client; when it drains it gets the newest frame, not a backlog,
and the gap shows in `seq`. A client that takes nothing at all for ICPG_STREAM_STALL_TIMEOUT_S s
(it stopped reading, or sent a close and never reads the answer) is disconnected and no longer
counted (`server.security.stalling_websocket_protocol`): without that, one that kept its socket
open held its slot for good. The loop (in the runtime process) never waits for a client: frames
come from shared memory.

Every frame carries `status` ("ok", "held", "fault", "stale"). When the runtime process dies,
each stream gets one last frame with status "dead" and is closed with code 1012 (service
restart; CLOSE_SOURCE_DEAD): reconnect once /api/health reports the runtime alive again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from typing import TYPE_CHECKING

from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketState

from server.stream import CLOSE_SOURCE_DEAD, FrameEncoder, StreamHub

if TYPE_CHECKING:
    from server.controller import Controller

__all__ = ["CLOSE_BAD_REQUEST", "CLOSE_SOURCE_DEAD", "CLOSE_TRY_LATER", "FrameEncoder",
           "StreamHub", "router"]

log = logging.getLogger(__name__)

router = APIRouter()

#: Close codes: 1008 policy violation (bad query), 1013 try again later (too many clients),
#: 1012 service restart (the runtime process died; the stream's source is gone).
CLOSE_BAD_REQUEST = 1008
CLOSE_TRY_LATER = 1013


def _parse_rate(raw: str | None, loop_rate: float) -> float:
    if raw is None:
        return min(100.0, loop_rate)
    try:
        rate = float(raw)
    except ValueError:
        raise ValueError(f"rate must be a number of Hz, got {raw!r}") from None
    if not math.isfinite(rate) or rate < 1 or rate > loop_rate:
        raise ValueError(f"rate must be between 1 and {loop_rate:g} Hz (the loop rate), got {raw!r}")
    return rate


@router.websocket("/ws/reference")
async def reference_stream(websocket: WebSocket) -> None:
    app = websocket.app
    controller: Controller = app.state.controller
    clients: set[WebSocket] = app.state.stream_clients
    try:
        rate = _parse_rate(websocket.query_params.get("rate"), controller.settings.loop_rate)
    except ValueError as exc:
        await websocket.accept()
        await websocket.close(code=CLOSE_BAD_REQUEST, reason=str(exc)[:120])
        return
    if len(clients) >= controller.settings.max_stream_clients:
        await websocket.accept()
        await websocket.close(code=CLOSE_TRY_LATER,
                              reason=f"at most {controller.settings.max_stream_clients} stream clients")
        return
    await websocket.accept()
    hub: StreamHub = app.state.stream_hub
    clients.add(websocket)
    client = hub.join(websocket, rate)
    receiver = asyncio.create_task(_drain_incoming(websocket))
    try:
        # the group sends; this task only waits for the client to go (or the group to end it)
        await asyncio.wait({client.ended, receiver}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        clients.discard(websocket)
        hub.leave(client, rate)
        receiver.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await receiver
        if websocket.application_state != WebSocketState.DISCONNECTED and \
                websocket.client_state != WebSocketState.DISCONNECTED:
            with contextlib.suppress(Exception):
                await websocket.close()


async def _drain_incoming(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends, so a close is noticed at once."""
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
    except Exception as exc:  # noqa: BLE001
        log.debug("stream receive ended: %r", exc)
