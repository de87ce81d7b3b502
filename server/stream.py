"""Fan-out of the reference stream: one sender per rate for all of its clients.

`StreamHub` keeps one `RateGroup` per distinct rate asked for. A group is one asyncio task
paced on absolute deadlines at its rate: at each deadline it reads the newest loop frame once,
serialises it once (`FrameEncoder`), and hands the same text to each of its clients. So 100
clients at 100 Hz cost 100 event-loop wake-ups a second, not 10,000 (one task per client did).
Ticks missed while the process did not run (a busy host) are made up, each with a newer frame,
as long as the group is at most `CATCH_UP_S` behind; beyond that they are dropped.

A send is started, never awaited by the group: `_start_send` runs the send coroutine up to its
first suspension. When the transport takes the frame at once (the usual case: uvicorn's send
only waits while writing is paused, i.e. the connection's write buffer is above its high-water
mark) it has finished there, with no task and no scheduling. When it has to wait, the rest is
handed to a small task and the client is skipped at the next ticks until that send is done: a
slow or stalled client delays no one, and when it drains it gets the newest frame, not a
backlog (the gap shows in `seq`). A client that takes nothing at all is disconnected by the
stall watchdog (`server.security.stalling_websocket_protocol`); its pending send then fails.

When the runtime process dies each client gets one last frame (status "dead") and is closed
with code 1012 (`CLOSE_SOURCE_DEAD`), and the group ends; so does a group whose last client
left. Used from the event-loop thread only.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Coroutine
from typing import TYPE_CHECKING

from starlette.websockets import WebSocket

from server.frame import Frame

if TYPE_CHECKING:
    from server.controller import Controller

log = logging.getLogger(__name__)

#: how far behind its deadlines a group makes up the ticks it missed (the event loop, or the
#: whole process, did not run: a busy host): each made-up tick sends a newer frame, one a loop
#: period at most, so a client keeps its rate through a short hole instead of losing it
CATCH_UP_S = 0.1

#: 1012 service restart: the runtime process died (the stream's source is gone)
CLOSE_SOURCE_DEAD = 1012


class FrameEncoder:
    """Caches the JSON text of the newest frame: serialised once however many groups send it."""

    def __init__(self) -> None:
        self._frame: Frame | None = None
        self._text = ""

    def encode(self, frame: Frame) -> str:
        """The stream message of `frame` (the cached text when `frame` is the last one)."""
        if frame is not self._frame:
            self._frame, self._text = frame, frame.to_json()
        return self._text


class StreamClient:
    """One stream client's state in its group: the last frame it was given, the send still
    waiting on its transport (None: none), and `ended`, done once the group is through with it
    (its connection failed, or it got the dead frame and its close)."""

    __slots__ = ("websocket", "last_seq", "pending", "ended")

    def __init__(self, websocket: WebSocket, ended: asyncio.Future[None]) -> None:
        self.websocket = websocket
        self.last_seq = -1
        self.pending: asyncio.Task[None] | None = None
        self.ended = ended

    def end(self) -> None:
        """Tell the client's handler the group is through with it."""
        if not self.ended.done():
            self.ended.set_result(None)

    def _send_done(self, task: asyncio.Task[None]) -> None:
        self.pending = None
        if task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            log.debug("stream send ended: %r", exc)
            self.end()


async def _resume(coro: Coroutine[object, None, None], waiting: object) -> None:
    """Drive `coro`, suspended on the future `waiting` (or on a bare yield, None), to its end:
    what a task does with it, for a send that could not finish at once."""
    try:
        while True:
            if waiting is None:
                await asyncio.sleep(0)
            else:
                # wait only: the coroutine itself takes the future's result (or its error)
                await asyncio.wait((waiting,))  # type: ignore[arg-type]
            waiting = coro.send(None)
    except StopIteration:
        return
    finally:
        coro.close()            # cancelled while waiting: unwinds the send's own cleanup


def _start_send(client: StreamClient, text: str) -> None:
    """Send `text` to `client` without waiting for it (see the module's docstring)."""
    coro = client.websocket.send_text(text)
    try:
        waiting = coro.send(None)
    except StopIteration:
        return                                    # the transport took it: done, nothing left
    except Exception as exc:  # noqa: BLE001 - gone (WebSocketDisconnect, RuntimeError, ...)
        log.debug("stream client gone: %r", exc)
        client.end()
        return
    client.pending = asyncio.get_running_loop().create_task(_resume(coro, waiting))
    client.pending.add_done_callback(client._send_done)


class RateGroup:
    """The clients at one rate and the one task that sends to all of them."""

    def __init__(self, hub: StreamHub, rate: float) -> None:
        self.hub = hub
        self.rate = rate
        self.clients: list[StreamClient] = []
        self.task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        controller = self.hub.controller
        loop = asyncio.get_running_loop()
        period = 1.0 / self.rate
        # a tick made up after a hole needs a newer loop frame: at most one a loop period
        poll = 1.0 / controller.settings.loop_rate
        # no newer frame at a tick (the loop is late too, or stalled): look again soon, keeping
        # the tick, but not at the loop rate for as long as a stalled loop sends nothing
        recheck = max(poll, period / 4)
        deadline = loop.time()
        sent_seq = -1
        try:
            while self.clients:
                if not controller.source_alive() and controller.supervisor is not None:
                    await self._source_died()
                    return
                seq = controller.latest_seq()
                now = loop.time()
                if seq == sent_seq:
                    wait = recheck
                else:
                    sent_seq = seq
                    self._send_round(seq)
                    deadline += period
                    wait = deadline - now if deadline > now else poll
                if deadline < now - CATCH_UP_S:    # a longer hole's ticks are dropped
                    deadline = now - CATCH_UP_S
                await asyncio.sleep(wait)
        except Exception:  # noqa: BLE001 - e.g. a frame that does not serialise
            log.exception("stream: the sender at %g Hz failed; its clients are closed", self.rate)
        finally:
            self.hub._group_ended(self)
            for client in self.clients:          # their handlers close them
                client.end()

    def _send_round(self, seq: int) -> None:
        """The newest frame (loop sequence number `seq`) to every client that does not have it
        and whose previous send is done: a client whose send still waits is skipped."""
        text = None
        for client in self.clients:
            if client.pending is None and client.last_seq != seq:
                if text is None:               # read and serialise once for the group
                    text = self.hub.encoder.encode(self.hub.controller.latest())
                client.last_seq = seq
                _start_send(client, text)

    async def _source_died(self) -> None:
        """Each client: the last frame (status "dead"), then close 1012."""
        self.hub._group_ended(self)          # a client arriving now starts a group of its own
        text = self.hub.controller.latest().to_json()
        clients, self.clients = self.clients, []
        await asyncio.gather(*(_last_frame(client, text) for client in clients))


async def _last_frame(client: StreamClient, text: str) -> None:
    try:
        if client.pending is not None:           # its frame still waiting: after it
            await asyncio.wait((client.pending,))
        await client.websocket.send_text(text)
        await client.websocket.close(code=CLOSE_SOURCE_DEAD,
                                     reason="the runtime process died; reconnect shortly")
    except Exception as exc:  # noqa: BLE001 - gone meanwhile
        log.debug("stream client gone before its last frame: %r", exc)
    finally:
        client.end()


class StreamHub:
    """Every stream client, in one `RateGroup` per distinct rate."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.encoder = FrameEncoder()
        self.groups: dict[float, RateGroup] = {}

    def join(self, websocket: WebSocket, rate: float) -> StreamClient:
        """Add an accepted `websocket` to the group of `rate` (started if there is none). Its
        handler waits on the returned client's `ended` and calls `leave` when it goes."""
        client = StreamClient(websocket, asyncio.get_running_loop().create_future())
        group = self.groups.get(rate)
        if group is None:
            group = self.groups[rate] = RateGroup(self, rate)
        group.clients.append(client)
        controller = self.controller
        if controller.source_alive() or controller.supervisor is None:
            client.last_seq = controller.latest_seq()       # its first frame now, not next tick
            _start_send(client, self.encoder.encode(controller.latest()))
        return client

    def leave(self, client: StreamClient, rate: float) -> None:
        """Take `client` out of its group; a send of it still waiting is cancelled."""
        group = self.groups.get(rate)
        if group is not None and client in group.clients:
            group.clients.remove(client)
        if client.pending is not None:
            client.pending.cancel()
        client.end()

    def _group_ended(self, group: RateGroup) -> None:
        if self.groups.get(group.rate) is group:
            del self.groups[group.rate]
