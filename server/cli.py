"""`icpg serve`: two processes. This one serves the REST/websocket API (uvicorn, main thread)
and the therapist console (web.console); the runtime process it starts (server.runtime) runs
the CPG loop, and is restarted holding the last posture if it dies.

Every Settings field is a flag (`--loop-rate 500`, `--no-simulate`, ...) and an environment
variable (`ICPG_LOOP_RATE=500`); a flag beats the variable, which beats the default. SIGINT and
SIGTERM stop the server gracefully: uvicorn closes the port, then the console stops, the
runtime process stops, its shared memory is unlinked and the history is closed.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import typing
from typing import Any

from pydantic import ValidationError

from server.config import Settings

log = logging.getLogger("icpg.serve")

# flags with a shorter spelling than the field name
_SHORT = {"loop_rate": "--rate", "history_path": "--history", "cors_origins": "--cors-origin"}


def _flag(name: str) -> str:
    return _SHORT.get(name, "--" + name.replace("_", "-"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icpg serve",
        description="Serve safe CPG joint references over REST and websocket, with the "
                    "therapist console. Each flag also has an ICPG_<NAME> environment variable.")
    for name, field in Settings.model_fields.items():
        help_text = f"{field.description or ''} (env ICPG_{name.upper()}; default {field.default!r})"
        annotation = field.annotation
        if annotation is bool:
            parser.add_argument(_flag(name), dest=name, action=argparse.BooleanOptionalAction,
                                default=None, help=help_text)
        elif typing.get_origin(annotation) is list:
            parser.add_argument(_flag(name), dest=name, action="append", default=None,
                                metavar="ORIGIN", help=help_text + "; repeat for several")
        else:
            parser.add_argument(_flag(name), dest=name, default=None, metavar=name.split("_")[-1].upper(),
                                help=help_text)
    return parser


def settings_from_args(argv: list[str]) -> Settings:
    """Settings from the environment, overridden by the flags in argv (raises SystemExit 2)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    overrides: dict[str, Any] = {k: v for k, v in vars(args).items() if v is not None}
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        problems = "; ".join(f"{_flag(str(e['loc'][0])) if e['loc'] else '?'}: {e['msg']}"
                             for e in exc.errors())
        parser.error(problems)
        raise  # unreachable


def _start_console(controller: Any, settings: Settings, therapy: Any = None) -> Any:
    """Start the therapist console when asked, and tell `/api/health` about it either way.
    `therapy`: the app's TherapyService (the console's therapy panel and reports), or None.

    Returns the running console, or None with --no-console. Raises when the console was asked
    for and cannot start (not importable, port taken, ...): `icpg serve` then exits non-zero.
    """
    report = getattr(controller, "set_console_status", None)
    if not settings.console:
        if report is not None:
            report(False, False, "disabled with --no-console", None)
        return None
    try:
        from web.console import Console

        console = Console(controller, settings.console_host, settings.console_port,
                          token=settings.token, allowed_origins=list(settings.console_origins),
                          allowed_hosts=list(getattr(settings, "allowed_hosts", []) or []),
                          max_message_bytes=settings.console_max_message_bytes,
                          therapy=therapy)
        console.start()
    except Exception as exc:
        reason = str(exc) or type(exc).__name__
        log.error("console could not start on %s:%d: %s", settings.console_host,
                  settings.console_port, reason)
        if report is not None:
            report(True, False, reason, None)
        raise RuntimeError(f"{reason} ({settings.console_host}:{settings.console_port})") from exc
    if report is not None:
        report(True, True, None, console.url)
    return console


def main(argv: list[str] | None = None) -> int:
    """Run the service until SIGINT/SIGTERM; returns the exit status."""
    settings = settings_from_args(list(sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from server.security import exposure_warnings
    for warning in exposure_warnings(settings):
        log.warning("%s", warning)
    from server.app import make_server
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
        print(f"icpg serve: {exc}", file=sys.stderr)
        controller.stop()
        return 2
    try:
        server, sock = make_server(controller, log_level=settings.log_level)
    except OSError as exc:
        print(f"icpg serve: cannot listen on {settings.host}:{settings.port}: {exc}", file=sys.stderr)
        controller.stop()
        return 2
    # uvicorn re-raises the signal it caught once it has shut down; these handlers make that
    # re-raise harmless so the cleanup below runs (runtime stopped, history closed)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: log.info("signal %d: shutting down", signum))
    try:
        console = _start_console(controller, settings,
                                 getattr(server.config.app.state, "therapy", None))
    except Exception as exc:  # noqa: BLE001
        print(f"icpg serve: the console could not start: {exc}; fix it, or serve the API "
              "alone with --no-console", file=sys.stderr)
        sock.close()
        controller.stop()
        return 2
    try:
        controller.start()
    except Exception as exc:  # noqa: BLE001
        print(f"icpg serve: the runtime process did not start: {exc}", file=sys.stderr)
        sock.close()
        if console is not None:
            console.stop()
        controller.stop()
        return 2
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
