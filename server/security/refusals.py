"""How the guards refuse a request before any route sees it, and how a refusal is recorded.

A refusal is answered as JSON `{"detail": message}` (a websocket handshake is closed, which the
server answers with HTTP 403). Refusals of state-changing calls are recorded in the history
(`RefusalRecorder`), like any other.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

from starlette.requests import Request
from starlette.types import Message, Scope, Send

from server.security.echo import JSONValue, SafeJSONResponse, safe_text

log = logging.getLogger("icpg.security")

#: methods that change state: they need JSON bodies and a same-site (or listed) Origin
STATE_CHANGING = frozenset({"POST", "PUT", "DELETE", "PATCH"})


class Refuser(Protocol):
    """Records a refusal in the history (`server.controller.Controller.refuse`)."""

    def refuse(self, kind: str, *, client: str, status_code: int, message: str,
               request: dict[str, JSONValue] | None = None) -> None: ...


@dataclass(frozen=True)
class Refusal:
    """A request refused before any route saw it."""

    status_code: int
    message: str
    headers: tuple[tuple[str, str], ...] = ()


def header_value(scope: Scope, name: bytes) -> str | None:
    """The first value of header `name` (lower-case bytes) of an ASGI `scope`, or None."""
    for key, value in scope.get("headers", ()):
        if key == name:
            return value.decode("latin-1")
    return None


@dataclass(frozen=True)
class RefusalRecorder:
    """Records the guards' refusals of state-changing calls in the history, one row each.
    With a token set, only for callers that present it: refusals of unauthenticated callers
    are left to the history's sampling of 401s (a flood must not grow the history); they are
    logged, rate-limited, instead."""

    refuser: Refuser
    token: str | None = None

    def record(self, scope: Scope, refusal: Refusal) -> None:
        if scope["type"] != "http" or scope.get("method") not in STATE_CHANGING:
            return
        # here, not at the top: the routes import the controller, which the guards do not need
        from server.routes.deps import client_id, has_token, kind_of_path

        request = Request(scope)
        kind = kind_of_path(request.url.path)
        if self.token and not has_token(request, self.token):
            log.info("refused %s %s from %s without the token: %d %s", scope.get("method"),
                     kind, client_id(request), refusal.status_code, refusal.message[:80])
            return
        try:
            self.refuser.refuse(kind, client=client_id(request), status_code=refusal.status_code,
                                message=refusal.message,
                                request={"method": scope.get("method"),
                                         "path": safe_text(str(scope.get("path", "")))})
        except Exception:  # noqa: BLE001 - the refusal is answered even if it cannot be recorded
            log.exception("could not record a refusal")


async def answer(scope: Scope, send: Send, refusal: Refusal,
                 recorder: RefusalRecorder | None) -> None:
    """Send `refusal` (JSON `{"detail": message}`; a websocket handshake is closed, which the
    server answers with HTTP 403) and record it (`RefusalRecorder`)."""
    if recorder is not None:
        recorder.record(scope, refusal)
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008, "reason": refusal.message[:120]})
        return
    response = SafeJSONResponse({"detail": refusal.message}, status_code=refusal.status_code,
                                headers=dict(refusal.headers))
    await response(scope, _no_receive, send)


async def _no_receive() -> Message:
    return {"type": "http.disconnect"}
