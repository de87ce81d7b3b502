"""The two uvicorn protocol subclasses the service needs: uvicorn has no public setting for
either, and this is the only module that touches uvicorn's internals.

`capped_protocol` makes the uvicorn HTTP/1.1 protocol (h11) hold at most `max_connections`
connections (the oldest idle one is closed to make room; when none is idle, the new one gets 503)
and close a connection that has no request in flight for `idle_timeout_s` (uvicorn's
`limit_concurrency` only answers 503 and evicts nothing; its `timeout_keep_alive` starts after
a response, so it never times out a connection that sends nothing, or half a request line).
`stalling_websocket_protocol` makes uvicorn's websocket protocol abort a connection whose peer
takes none of the data waiting for it for `ICPG_STREAM_STALL_TIMEOUT_S` (a stream client that
stopped reading, or never reads the answer to its close, held its slot and its connection for
good).

What they rely on, besides asyncio's Protocol callbacks (`connection_made`, `connection_lost`,
`resume_writing`), is pinned: `pyproject.toml` bounds uvicorn's version, and
`tests/test_uvicorn_protocols.py` fails when any of it changes:

- `H11Protocol`: `connections` (the server's set of live connections, HTTP and websocket; an
  upgraded connection leaves it), `cycle` (None before the first request, else the request's
  cycle with `response_complete`), `on_response_complete()` (called once a response is sent),
  `transport`, `loop`, `client` (the peer's `(host, port)`);
- `WebSocketsSansIOProtocol` (what `ws="auto"` picks with `websockets` installed): `writable`
  (an `asyncio.Event` cleared while writing is paused), `disconnected`, `transport`, `loop`,
  `client`.
"""

from __future__ import annotations

import asyncio
import logging
import time

from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

from server.security.connections import ConnectionLimits

log = logging.getLogger("icpg.security")

_BUSY_BODY = b'{"detail":"too many connections busy at once; try again in a moment"}'
_BUSY_503 = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n"
             b"connection: close\r\ncontent-length: %d\r\n\r\n%s" % (len(_BUSY_BODY), _BUSY_BODY))


def capped_protocol(limits: ConnectionLimits) -> type[H11Protocol]:
    """uvicorn's h11 HTTP protocol with the connection cap and idle timeout of `limits`
    (pass as `uvicorn.Config(http=...)`)."""

    class CappedH11Protocol(H11Protocol):
        """H11Protocol that keeps the number of connections and their idle time bounded."""

        _limits = limits

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            self._idle_since = time.monotonic()
            self._idle_timer: asyncio.TimerHandle | None = None
            super().connection_made(transport)
            if len(self.connections) > self._limits.max_connections and not self._make_room():
                peer = "%s:%d" % self.client if self.client else "?"
                log.warning("connection cap (%d, ICPG_MAX_CONNECTIONS) reached and every "
                            "connection is busy: refused %s", self._limits.max_connections, peer)
                transport.write(_BUSY_503)
                transport.close()
                self.connections.discard(self)
                return
            self._idle_timer = self.loop.call_later(self._limits.idle_timeout_s, self._check_idle)

        def _make_room(self) -> bool:
            """Close the connection idle the longest (not this one); False when none is idle."""
            idle = [c for c in self.connections
                    if c is not self and isinstance(c, CappedH11Protocol) and c._idle()]
            if not idle:
                return False
            oldest = min(idle, key=lambda c: c._idle_since)
            log.warning("connection cap (%d, ICPG_MAX_CONNECTIONS) reached: closed the idle "
                        "connection longest idle to admit a new one", self._limits.max_connections)
            oldest._close()
            return True

        def _idle(self) -> bool:
            return self.cycle is None or self.cycle.response_complete

        def _close(self) -> None:
            self.connections.discard(self)
            if self._idle_timer is not None:
                self._idle_timer.cancel()
            if not self.transport.is_closing():
                self.transport.close()

        def _check_idle(self) -> None:
            self._idle_timer = None
            if self not in self.connections or self.transport.is_closing():
                return                          # closed, or upgraded to a websocket
            now = time.monotonic()
            if not self._idle():
                wait = self._limits.idle_timeout_s
            elif now - self._idle_since >= self._limits.idle_timeout_s:
                self._close()
                return
            else:
                wait = self._limits.idle_timeout_s - (now - self._idle_since)
            self._idle_timer = self.loop.call_later(max(wait, 0.05), self._check_idle)

        def on_response_complete(self) -> None:
            self._idle_since = time.monotonic()
            super().on_response_complete()

        def connection_lost(self, exc: Exception | None) -> None:
            if self._idle_timer is not None:
                self._idle_timer.cancel()
                self._idle_timer = None
            super().connection_lost(exc)

    return CappedH11Protocol


def stalling_websocket_protocol(stall_timeout_s: float) -> type[WebSocketsSansIOProtocol]:
    """uvicorn's websocket protocol (websockets, sans-I/O: what `ws="auto"` picks) that aborts
    a connection whose peer takes none of the data waiting for it for `stall_timeout_s` s
    (pass as `uvicorn.Config(ws=...)`).

    Why: uvicorn only ever closes a websocket gracefully (`transport.close()`), which waits until
    the write buffer is flushed. A peer that stopped reading but keeps its socket (a stuck
    process, a host gone without a FIN or RST) never lets it flush, so the connection was held
    for good: its stream slot too, since the app is told of a disconnect only when the connection
    is lost, and even after uvicorn's own keepalive gave up on the peer (no pong: it sends 1011
    and closes, gracefully). So was a peer that sends a close frame and never reads the answer.
    Stalled means: data waits (writing paused above the high-water mark, or a close pending
    behind unsent data) and none of it was taken since the last check; a slow reader that takes
    some keeps its stream. The abort loses the connection at once: the app's blocked send raises
    and its receive gets `websocket.disconnect`.
    """
    every = min(1.0, stall_timeout_s / 4)

    class StallingWebSocketProtocol(WebSocketsSansIOProtocol):
        """WebSocketsSansIOProtocol with a stall watchdog (see `stalling_websocket_protocol`)."""

        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            super().connection_made(transport)
            self._stalled_since: float | None = None
            self._last_buffered = 0
            self._watchdog: asyncio.TimerHandle | None = self.loop.call_later(every, self._watch)

        def _watch(self) -> None:
            self._watchdog = None
            if self.disconnected:
                return
            buffered = self.transport.get_write_buffer_size()
            waiting = buffered > 0 and (not self.writable.is_set() or self.transport.is_closing())
            now = self.loop.time()
            if not waiting or buffered < self._last_buffered:      # nothing waits, or progress
                self._stalled_since = None
            elif self._stalled_since is None:
                self._stalled_since = now
            elif now - self._stalled_since >= stall_timeout_s:
                peer = "%s:%d" % self.client if self.client else "?"
                log.info("websocket %s took no data for %.0f s (%d bytes waiting): aborted "
                         "(ICPG_STREAM_STALL_TIMEOUT_S)", peer, now - self._stalled_since, buffered)
                self.transport.abort()
                return
            self._last_buffered = buffered
            self._watchdog = self.loop.call_later(every, self._watch)

        def resume_writing(self) -> None:
            self._stalled_since = None             # the peer took data (and more may come now)
            super().resume_writing()

        def connection_lost(self, exc: Exception | None) -> None:
            if self._watchdog is not None:
                self._watchdog.cancel()
                self._watchdog = None
            super().connection_lost(exc)

    return StallingWebSocketProtocol
