"""`WS /ws/reference?rate=R`: the reference stream, latest frame wins.

Each client gets its own sender task on the event loop, paced on absolute deadlines at the rate
it asked for (1 Hz to the loop rate). At each deadline the task sends the newest loop frame, if
it has not sent that one already. A client that reads slowly (or not at all) only blocks its
own task inside `send` (the transport's write buffer is bounded); when it drains, it gets the
newest frame, not a backlog, and the gap shows in `seq`. A client that takes nothing at all for
ICPG_STREAM_STALL_TIMEOUT_S s (it stopped reading, or sent a close and never reads the answer)
is disconnected and no longer counted (`server.security.stalling_websocket_protocol`): without
that, one that kept its socket open held its slot for good. The loop (in the runtime process)
never waits for a client: frames come from shared memory.

Every frame carries `status` ("ok", "held", "fault", "stale"). When the runtime process dies,
each stream gets one last frame with status "dead" and is closed with code 1012 (service
restart; CLOSE_SOURCE_DEAD): reconnect once /api/health reports the runtime alive again.

A frame is serialised once per loop sequence number, however many clients send it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from typing import TYPE_CHECKING

from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketDisconnect, WebSocketState

from server.frame import Frame

if TYPE_CHECKING:
    from server.controller import Controller

log = logging.getLogger(__name__)

router = APIRouter()

#: Close codes: 1008 policy violation (bad query), 1013 try again later (too many clients),
#: 1012 service restart (the runtime process died; the stream's source is gone).
CLOSE_BAD_REQUEST = 1008
CLOSE_TRY_LATER = 1013
CLOSE_SOURCE_DEAD = 1012


class FrameEncoder:
    """Caches the JSON text of the newest frame (used from the event-loop thread only)."""

    def __init__(self) -> None:
        self._frame: Frame | None = None
        self._text = ""

    def encode(self, frame: Frame) -> str:
        if frame is not self._frame:
            self._frame, self._text = frame, frame.to_json()
        return self._text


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
    clients.add(websocket)
    sender = asyncio.create_task(_send_frames(websocket, controller, app.state.frame_encoder, rate))
    receiver = asyncio.create_task(_drain_incoming(websocket))
    try:
        await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        clients.discard(websocket)
        for task in (sender, receiver):
            task.cancel()
        for task in (sender, receiver):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if websocket.application_state != WebSocketState.DISCONNECTED and \
                websocket.client_state != WebSocketState.DISCONNECTED:
            with contextlib.suppress(Exception):
                await websocket.close()


async def _send_frames(websocket: WebSocket, controller: Controller, encoder: FrameEncoder,
                       rate: float) -> None:
    loop = asyncio.get_running_loop()
    period = 1.0 / rate
    deadline = loop.time()
    last_seq = -1
    try:
        while True:
            if not controller.source_alive() and controller.supervisor is not None:
                frame = controller.latest()            # the last frame, status "dead"
                await websocket.send_text(frame.to_json())
                await websocket.close(code=CLOSE_SOURCE_DEAD,
                                      reason="the runtime process died; reconnect shortly")
                return
            if controller.latest_seq() != last_seq:
                frame = controller.latest()
                last_seq = frame.seq
                await websocket.send_text(encoder.encode(frame))
            deadline += period
            now = loop.time()
            if deadline < now - period:        # more than a period behind: drop, do not burst
                deadline = now
            await asyncio.sleep(max(0.0, deadline - now))
    except (WebSocketDisconnect, RuntimeError, OSError) as exc:
        log.debug("stream client gone: %r", exc)
    except Exception as exc:  # noqa: BLE001 - e.g. the protocol's ConnectionClosed
        log.debug("stream send ended: %r", exc)


async def _drain_incoming(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends, so a close is noticed at once."""
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
    except Exception as exc:  # noqa: BLE001
        log.debug("stream receive ended: %r", exc)
