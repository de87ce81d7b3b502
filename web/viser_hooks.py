"""The one place the console reaches into viser's internals (tested with viser 1.1.1 and
websockets 16.1; `pyproject.toml` pins both to that range).

viser 1.1 has no public hook on its websocket server: no way to check an opening handshake, or
to limit a browser's messages, before viser reads them. A front server that checks and then
proxies to viser would not do either: viser's own port would stay open, unchecked, to every web
page in the therapist's browser (a page may open a websocket to any port of 127.0.0.1). So the
console's gate (`web.auth.ConsoleGate`) goes into viser's own server, and this module is where:

- `guard_viser(gate)`: while a `viser.ViserServer` starts, its call of
  `websockets.asyncio.server.serve` (told apart from other callers by its handler, viser's
  `WebsockServer._background_worker.<locals>.ws_handler`) gets the gate's `process_request`,
  `max_size` and `max_queue`;
- `live_connections(server)`: viser's websockets connection of each client by client id
  (`WebsockServer._live_connections`), so the console knows whom the gate admitted on a client's
  connection, and the heartbeat can ping the tab that holds control.

`tests/test_viser_hooks.py` fails when an installed viser or websockets no longer has what these
rely on; `Console.start` refuses to serve when the gate did not go in.
"""

from __future__ import annotations

import threading
from collections.abc import Awaitable, Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import TYPE_CHECKING, cast

import viser
import websockets.asyncio.server as ws_server
from websockets.asyncio.server import ServerConnection

if TYPE_CHECKING:
    from web.auth import ConsoleGate, ViserHttp

#: The versions these hooks were written against (a test checks the installed ones).
TESTED_VISER = "1.1"
TESTED_WEBSOCKETS = "16.1"
#: The qualified name of viser's websocket handler, as `serve` receives it.
VISER_HANDLER = "WebsockServer._background_worker.<locals>.ws_handler"
#: Most messages a connection buffers from a browser before it stops reading (websockets'
#: `max_queue`): with `max_message_bytes` it bounds what one tab can make the console hold.
MAX_QUEUE = 16

_PATCH_LOCK = threading.Lock()

Handler = Callable[[ServerConnection], Awaitable[None]]


@contextmanager
def guard_viser(gate: ConsoleGate) -> Iterator[list[bool]]:
    """While active, the websocket server a `viser.ViserServer` starts goes through `gate`.

    Yields a list that holds True once the gate was installed; the caller must check it (a viser
    whose server no longer matches would otherwise start unguarded). `serve` is swapped only
    for the `with` block (viser binds its port inside its constructor), under a lock.
    """
    installed: list[bool] = []
    original = ws_server.serve

    def serve(handler: Handler, *args: object, **kwargs: object) -> ws_server.serve:
        if getattr(handler, "__qualname__", "") == VISER_HANDLER:
            kwargs["process_request"] = gate.wrap(cast("ViserHttp | None",
                                                       kwargs.get("process_request")))
            kwargs["max_size"] = gate.max_message_bytes
            kwargs["max_queue"] = MAX_QUEUE
            installed.append(True)
        return original(handler, *args, **kwargs)  # type: ignore[arg-type]

    with _PATCH_LOCK:
        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield installed
        finally:
            ws_server.serve = original  # type: ignore[misc]


def live_connections(server: viser.ViserServer) -> Mapping[int, ServerConnection] | None:
    """viser's websockets connection of each connected client, by client id; None when this
    viser keeps them elsewhere (then nobody can be matched to the gate's record)."""
    live = getattr(getattr(server, "_websock_server", None), "_live_connections", None)
    return live if isinstance(live, Mapping) else None
