"""The uvicorn internals `server/security/uvicorn_protocols.py` relies on, checked one by one, so
a uvicorn release that changes any of them fails here, by name, instead of as a connection that
is silently never capped, timed out or aborted.

The version range in `pyproject.toml` must have an upper bound that the installed uvicorn is
inside; each method the subclasses override has the signature they call; the names the
subclasses add shadow nothing of uvicorn's; and, on a live loopback server built from the two
protocols, each attribute they read holds what they expect: before a request, after a response,
across a websocket upgrade and after the peer leaves.
"""

from __future__ import annotations

import asyncio
import base64
import functools
import inspect
import os
import tomllib
from pathlib import Path

import pytest
import uvicorn
from packaging.requirements import Requirement
from packaging.version import Version
from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol
from uvicorn.server import ServerState

from server.security.connections import ConnectionLimits
from server.security.uvicorn_protocols import capped_protocol, stalling_websocket_protocol

REPO = Path(__file__).resolve().parents[1]
#: the attributes each subclass adds (on the class or the instance); uvicorn must not use them
ADDED_H11 = ("_limits", "_idle_since", "_idle_timer", "_make_room", "_idle", "_close",
             "_check_idle")
ADDED_WS = ("_stalled_since", "_last_buffered", "_watchdog", "_watch")


def _uvicorn_requirement() -> Requirement:
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (line,) = [d for d in deps if Requirement(d).name == "uvicorn"]
    return Requirement(line)


def test_the_uvicorn_range_is_bounded_and_holds_the_installed_version():
    spec = _uvicorn_requirement().specifier
    assert any(s.operator in ("<", "<=", "==", "~=") for s in spec), \
        f"pin an upper bound on uvicorn ({spec}): server.security.uvicorn_protocols uses its internals"
    assert Version(uvicorn.__version__) in spec, \
        f"uvicorn {uvicorn.__version__} is outside {spec}: check this file's tests, then move the bound"


@pytest.mark.parametrize(("cls", "method", "params"), [
    (H11Protocol, "connection_made", ["self", "transport"]),
    (H11Protocol, "connection_lost", ["self", "exc"]),
    (H11Protocol, "on_response_complete", ["self"]),
    (WebSocketsSansIOProtocol, "connection_made", ["self", "transport"]),
    (WebSocketsSansIOProtocol, "connection_lost", ["self", "exc"]),
    (WebSocketsSansIOProtocol, "resume_writing", ["self"]),
])
def test_the_overridden_methods_keep_their_signature(cls, method, params):
    found = getattr(cls, method, None)
    assert callable(found), f"uvicorn's {cls.__name__}.{method} is gone"
    assert list(inspect.signature(found).parameters) == params, \
        f"uvicorn's {cls.__name__}.{method} changed: {inspect.signature(found)}"


@pytest.mark.parametrize(("base", "added"), [(H11Protocol, ADDED_H11),
                                             (WebSocketsSansIOProtocol, ADDED_WS)])
def test_the_added_names_shadow_nothing_of_uvicorn(base, added):
    source = inspect.getsource(inspect.getmodule(base))
    clash = [name for name in added if hasattr(base, name) or f"self.{name}" in source]
    assert not clash, f"uvicorn's {base.__name__} now uses {clash}: rename ours"


async def _app(scope, receive, send) -> None:
    if scope["type"] == "http":
        await send({"type": "http.response.start", "status": 200,
                    "headers": [(b"content-length", b"2")]})
        await send({"type": "http.response.body", "body": b"ok"})
    elif scope["type"] == "websocket":
        await receive()                                   # websocket.connect
        await send({"type": "websocket.accept"})
        while (await receive())["type"] != "websocket.disconnect":
            pass


async def _settle(condition, what: str) -> None:
    for _ in range(200):
        if condition():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(what)


async def _exercise() -> None:
    loop = asyncio.get_running_loop()
    http = capped_protocol(ConnectionLimits(max_connections=8, idle_timeout_s=60.0))
    ws = stalling_websocket_protocol(60.0)
    config = Config(_app, http=http, ws=ws, log_config=None, lifespan="off")
    config.load()
    assert config.http_protocol_class is http and config.ws_protocol_class is ws, \
        "uvicorn.Config no longer takes protocol classes as http= and ws="
    state = ServerState()
    server = await loop.create_server(
        functools.partial(http, config=config, server_state=state, app_state={}), "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        # a connection that has sent nothing yet
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        await _settle(lambda: len(state.connections) == 1, "connection_made did not add to "
                      "server_state.connections")
        (proto,) = state.connections
        assert isinstance(proto, http)
        assert proto.connections is state.connections, "H11Protocol.connections is not the server's set"
        assert proto.cycle is None, "H11Protocol.cycle is not None before the first request"
        assert proto.client == writer.get_extra_info("sockname")[:2], "H11Protocol.client changed"
        assert isinstance(proto.transport, asyncio.Transport) and proto.loop is loop
        # after a response: the cycle is complete and on_response_complete was called
        before = proto._idle_since
        writer.write(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert (await reader.readuntil(b"ok")).startswith(b"HTTP/1.1 200")
        await _settle(lambda: proto.cycle is not None and proto.cycle.response_complete,
                      "H11Protocol.cycle.response_complete is not set after a response")
        assert proto._idle_since > before, "H11Protocol.on_response_complete was not called"
        writer.close()
        await _settle(lambda: not state.connections, "connection_lost did not leave the set")

        # a websocket upgrade: the h11 protocol leaves the set, the websocket one joins it
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        key = base64.b64encode(os.urandom(16))
        writer.write(b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
                     b"Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
                     b"Sec-WebSocket-Key: " + key + b"\r\n\r\n")
        assert (await reader.readuntil(b"\r\n\r\n")).startswith(b"HTTP/1.1 101")
        await _settle(lambda: len(state.connections) == 1
                      and isinstance(next(iter(state.connections)), ws),
                      "an upgraded connection did not move from the h11 protocol to the websocket one")
        (wsp,) = state.connections
        assert wsp.disconnected is False and isinstance(wsp.writable, asyncio.Event)
        assert wsp.writable.is_set(), "WebSocketsSansIOProtocol.writable is not set while writable"
        wsp.pause_writing()
        assert not wsp.writable.is_set(), "pause_writing no longer clears .writable"
        wsp.resume_writing()
        assert wsp.writable.is_set(), "resume_writing no longer sets .writable"
        assert isinstance(wsp.transport, asyncio.Transport) and wsp.loop is loop
        assert wsp.client == writer.get_extra_info("sockname")[:2]
        assert wsp._watchdog is not None
        writer.close()
        await _settle(lambda: wsp.disconnected, "WebSocketsSansIOProtocol.disconnected is not set "
                      "once the peer left")
        assert wsp._watchdog is None
    finally:
        server.close()
        await server.wait_closed()


def test_the_attributes_read_hold_what_the_subclasses_expect():
    asyncio.run(asyncio.wait_for(_exercise(), 30.0))
