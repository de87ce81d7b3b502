"""The console's hooks into viser (`web.viser_hooks`) against the installed viser and websockets:
these fail, loudly, when a new release no longer has what the hooks rely on; then read the new
release, adapt `web/viser_hooks.py` and raise the pins in `pyproject.toml`."""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import Mapping

import pytest
import viser
import websockets
import websockets.asyncio.server as ws_server
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from web.auth import ConsoleGate
from web.viser_hooks import (TESTED_VISER, TESTED_WEBSOCKETS, VISER_HANDLER, guard_viser,
                             live_connections)


def test_installed_versions_are_the_tested_ones() -> None:
    assert viser.__version__.startswith(TESTED_VISER + "."), (
        f"viser {viser.__version__}: web/viser_hooks.py was tested with {TESTED_VISER}.x")
    assert websockets.__version__.startswith(TESTED_WEBSOCKETS), (
        f"websockets {websockets.__version__}: web/viser_hooks.py was tested with "
        f"{TESTED_WEBSOCKETS}.x")


def test_the_swapped_serve_is_the_one_viser_calls() -> None:
    """guard_viser swaps `websockets.asyncio.server.serve` and passes these keywords to it;
    viser must call it through the module attribute, with its handler named as matched."""
    serve = ws_server.serve
    assert inspect.isclass(serve) and serve.__module__ == "websockets.asyncio.server"
    params = inspect.signature(serve.__init__).parameters
    for name in ("handler", "host", "port", "process_request", "max_size", "max_queue"):
        assert name in params, f"websockets' serve() lost its {name!r} parameter"
    worker = inspect.getsource(viser.infra.WebsockServer._background_worker)
    assert "websockets.asyncio.server.serve(" in worker
    assert "async def ws_handler(" in worker and VISER_HANDLER.endswith(".ws_handler")
    assert "process_request=" in worker
    assert "self._live_connections[client_id] = connection" in worker
    assert "_live_connections" in inspect.getsource(viser.infra.WebsockServer.__init__)


def test_a_started_viser_goes_through_the_gate() -> None:
    """A real ViserServer started under guard_viser: the gate is in, `serve` is put back, the
    clients' connections can be read, and a foreign page's websocket is refused."""
    original = ws_server.serve
    refusals: list[tuple] = []
    gate = ConsoleGate(None, on_refusal=lambda *args: refusals.append(args))
    with guard_viser(gate) as installed:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        assert installed == [True] and ws_server.serve is original
        assert isinstance(live_connections(server), Mapping)
        assert isinstance(server.get_event_loop(), asyncio.AbstractEventLoop)
        url = f"ws://127.0.0.1:{server.get_port()}/"
        with pytest.raises(InvalidStatus) as refused:
            connect(url, origin="http://evil.example", open_timeout=10,
                    subprotocols=[f"viser-v{viser.__version__}"])
        assert refused.value.response.status_code == 403 and len(refusals) == 1
    finally:
        server.stop()
