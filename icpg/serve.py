"""`icpg serve`: the composition root of the service, the one place that builds it all.

Two processes. This one serves the REST/websocket API (uvicorn, main thread) and the therapist
console (`web.console`); the runtime process it starts (`server.runtime`) runs the CPG loop,
and is restarted holding the last posture if it dies. Built in this order, each part given the
ones before it:

    settings (`server.cli`: flags over ICPG_* variables over defaults)
    -> controller (`server.controller.Controller`): it launches the runtime process and opens
       the history (`server.storage`) while the runtime boots
    -> therapy service (`server.therapy.service.TherapyService`)
    -> FastAPI app and uvicorn server (`server.app`; the app's lifespan starts and stops the
       therapy service)
    -> console (`web.console.Console`, unless --no-console)

It lives above both `server` and `web` (the service never imports its console). SIGINT and
SIGTERM stop the server gracefully: uvicorn closes the port, then the console stops, the
runtime process stops, its shared memory is unlinked and the history is closed.
"""

from __future__ import annotations

import gc
import logging
import signal
import socket
import sys
from typing import TYPE_CHECKING

from server.cli import settings_from_args
from server.config import Settings

if TYPE_CHECKING:
    from server.controller import Controller
    from server.therapy.service import TherapyService
    from web.console import Console

log = logging.getLogger("icpg.serve")


def start_console(controller: Controller, therapy: TherapyService,
                  settings: Settings) -> Console | None:
    """Start the therapist console when asked, and tell `/api/health` about it either way.
    `therapy`: the service's therapy (the console's therapy panel and reports).

    Returns the running console, or None with --no-console. Raises when the console was asked
    for and cannot start (not importable, port taken, ...): `icpg serve` then exits non-zero.
    """
    if not settings.console:
        controller.set_console_status(False, False, "disabled with --no-console", None)
        return None
    try:
        from web.console import Console

        console = Console(controller, settings.console_host, settings.console_port,
                          token=settings.token, allowed_origins=list(settings.console_origins),
                          allowed_hosts=list(settings.allowed_hosts),
                          max_message_bytes=settings.console_max_message_bytes,
                          therapy=therapy)
        console.start()
    except Exception as exc:
        reason = str(exc) or type(exc).__name__
        log.error("console could not start on %s:%d: %s", settings.console_host,
                  settings.console_port, reason)
        controller.set_console_status(True, False, reason, None)
        raise RuntimeError(f"{reason} ({settings.console_host}:{settings.console_port})") from exc
    controller.set_console_status(True, True, None, console.url)
    return console


def _give_up(message: str, controller: Controller, sock: socket.socket | None = None,
             console: Console | None = None) -> int:
    """Say why `icpg serve` cannot run (one line, no traceback), undo what was started, and
    return the exit status 2."""
    print(f"icpg serve: {message}", file=sys.stderr)
    if sock is not None:
        sock.close()
    if console is not None:
        console.stop()
    controller.stop()
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the service until SIGINT/SIGTERM; returns the exit status."""
    settings = settings_from_args(list(sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from server.security import exposure_warnings
    for warning in exposure_warnings(settings):
        log.warning("%s", warning)
    from server.controller import Controller

    try:
        controller = Controller(settings)
    except Exception as exc:  # noqa: BLE001 - one clear line, not a traceback
        print(f"icpg serve: {exc}", file=sys.stderr)
        return 2
    try:
        # the runtime process imports and warms up (seconds) while the history opens and the
        # console starts
        controller.launch()
    except Exception as exc:  # noqa: BLE001
        return _give_up(str(exc), controller)
    # the web stack (FastAPI, about 1.1 s of imports) loads while the runtime boots
    from server.app import create_app, make_server
    from server.therapy.service import TherapyService

    therapy = TherapyService(controller)
    try:
        server, sock = make_server(create_app(controller, therapy), settings,
                                   log_level=settings.log_level)
    except OSError as exc:
        return _give_up(f"cannot listen on {settings.host}:{settings.port}: {exc}", controller)
    # uvicorn re-raises the signal it caught once it has shut down; these handlers make that
    # re-raise harmless so the cleanup below runs (runtime stopped, history closed)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: log.info("signal %d: shutting down", signum))
    try:
        console = start_console(controller, therapy, settings)
    except Exception as exc:  # noqa: BLE001
        return _give_up(f"the console could not start: {exc}; fix it, or serve the API alone "
                        "with --no-console", controller, sock)
    try:
        controller.start()
    except Exception as exc:  # noqa: BLE001
        return _give_up(f"the runtime process did not start: {exc}", controller, sock, console)
    # everything built so far lives until shutdown: out of the cyclic collector's reach
    gc.collect()
    gc.freeze()
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
        if console is not None:
            try:
                console.stop()
            except Exception:  # noqa: BLE001
                log.exception("console did not stop cleanly")
        controller.stop()
        log.info("stopped: runtime stopped, shared memory released, history closed")
    return 0 if server.started else 1
