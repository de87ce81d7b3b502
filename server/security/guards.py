"""The ASGI guards that judge a request by its head alone (outermost first, as
`server.app.create_app` wires them, with `server.security.body.BodyGuard` inside them):

- `HeaderGuard`: request target and headers at most `MAX_HEADER_BYTES` together (431).
- `HostGuard`: the `Host` header must name this server (loopback names, the bound address,
  `ICPG_ALLOWED_HOSTS`): a DNS-rebinding page cannot talk to a loopback service. 400 otherwise;
  a websocket handshake is refused (HTTP 403).
- `OriginGuard`: a browser's `Origin` on a state-changing call (POST/PUT/DELETE/PATCH) or on a
  websocket handshake must be this server's own origin or listed in `ICPG_CORS_ORIGINS`: 403
  otherwise (a foreign page cannot command the robot or read the stream, token or not).
"""

from __future__ import annotations

from starlette.types import ASGIApp, Receive, Scope, Send

from server.security.echo import safe_text
from server.security.hosts import host_allowed, origin_allowed
from server.security.refusals import (STATE_CHANGING, Refusal, RefusalRecorder, answer,
                                      header_value)

#: longest request target plus headers, bytes (h11 gets the same limit for an incomplete head)
MAX_HEADER_BYTES = 16384


class HeaderGuard:
    """Refuses a request whose target and headers together exceed `max_bytes` (431). h11
    refuses an incomplete head over its limit itself; this also bounds a complete one that
    arrived in one read."""

    def __init__(self, app: ASGIApp, *, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            size = len(scope.get("raw_path") or b"") + len(scope.get("query_string") or b"")
            size += sum(len(k) + len(v) + 4 for k, v in scope.get("headers", ()))
            if size > self.max_bytes:
                await answer(scope, send, Refusal(
                    431, f"request target and headers over {self.max_bytes} bytes",
                    (("connection", "close"),)), None)
                return
        await self.app(scope, receive, send)


class HostGuard:
    """Refuses a request whose `Host` header is not one of `allowed` (400; websocket: 403)."""

    def __init__(self, app: ASGIApp, *, allowed: list[str], refuser: RefusalRecorder | None = None) -> None:
        self.app, self.allowed, self.refuser = app, allowed, refuser

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            host = header_value(scope, b"host")
            if not host_allowed(host, self.allowed):
                shown = safe_text(host, 80) if host else "(none)"
                await answer(scope, send, Refusal(
                    400, f"Host {shown!r} is not served here; add it to ICPG_ALLOWED_HOSTS "
                         "(loopback names and the bound address are always served)"), self.refuser)
                return
        await self.app(scope, receive, send)


class OriginGuard:
    """Refuses a state-changing call or websocket handshake from a foreign `Origin` (403).
    Requests without `Origin` (curl, the Python client, servers) pass: the token guards them."""

    def __init__(self, app: ASGIApp, *, listed: list[str], refuser: RefusalRecorder | None = None) -> None:
        self.app, self.listed, self.refuser = app, listed, refuser

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        checked = scope["type"] == "websocket" or (
            scope["type"] == "http" and scope.get("method") in STATE_CHANGING)
        if checked:
            origin = header_value(scope, b"origin")
            if origin is not None and not origin_allowed(origin, scope, self.listed):
                await answer(scope, send, Refusal(
                    403, f"Origin {safe_text(origin, 80)!r} may not call this: a browser page may "
                         "change state or open the stream only from an origin listed in "
                         "ICPG_CORS_ORIGINS"), self.refuser)
                return
        await self.app(scope, receive, send)
