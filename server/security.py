"""The API's outer defences: what a request must look like before any route sees it, how many
connections the server holds, what is echoed back, and what is logged about floods.

ASGI middlewares (outermost first, as `server.app.create_app` wires them):

- `HeaderGuard`: request target and headers at most `MAX_HEADER_BYTES` together (431).
- `HostGuard`: the `Host` header must name this server (loopback names, the bound address,
  `ICPG_ALLOWED_HOSTS`): a DNS-rebinding page cannot talk to a loopback service. 400 otherwise;
  a websocket handshake is refused (HTTP 403).
- `OriginGuard`: a browser's `Origin` on a state-changing call (POST/PUT/DELETE/PATCH) or on a
  websocket handshake must be this server's own origin or listed in `ICPG_CORS_ORIGINS`: 403
  otherwise (a foreign page cannot command the robot or read the stream, token or not).
- `BodyGuard`: a body over `ICPG_MAX_BODY_BYTES` is refused with 413 before it is read whole
  (from `Content-Length` at once, else while the bytes stream in); a state-changing call with a
  body needs `Content-Type: application/json` (415); its body must be UTF-8 JSON whose strings
  hold no lone surrogate and no NUL, nested at most `MAX_JSON_DEPTH` deep (422); it must arrive
  within `BODY_TIMEOUT_S` (408).

Refusals of state-changing calls are recorded in the history (`RefusalRecorder`), like any other.

`capped_protocol` makes the uvicorn HTTP/1.1 protocol (h11) hold at most `max_connections`
connections (the oldest idle one is closed to make room; when none is idle, the new one gets 503)
and close a connection that has no request in flight for `idle_timeout_s` (uvicorn alone never
times out a connection that sends nothing, or half a request line).
`stalling_websocket_protocol` makes uvicorn's websocket protocol abort a connection whose peer
takes none of the data waiting for it for `ICPG_STREAM_STALL_TIMEOUT_S` (a stream client that
stopped reading, or never reads the answer to its close, held its slot and its connection for
good).

`RateLimitFilter` keeps floods out of the log: a message (template) repeated within
`interval_s` is dropped and counted, and the next one that passes says how many were dropped.

Anything echoed back or stored (`safe_text`, `safe_jsonable`) is cut to `ECHO_CHARS`
characters per string, `ECHO_ITEMS` items per list or object and `ECHO_DEPTH` levels; lone
surrogates become U+FFFD. `SafeJSONResponse` renders any str (lone surrogates as `\\uXXXX`).
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import math
import re
import time
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from dataclasses import dataclass
from typing import Any, Protocol

from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse

log = logging.getLogger("icpg.security")

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: methods that change state: they need JSON bodies and a same-site (or listed) Origin
STATE_CHANGING = frozenset({"POST", "PUT", "DELETE", "PATCH"})
#: host names always served (loopback)
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
#: most characters of one string echoed back or stored; more is cut with a note
ECHO_CHARS = 200
#: most items of one list or object echoed back or stored
ECHO_ITEMS = 20
#: deepest nesting echoed back or stored
ECHO_DEPTH = 6
#: deepest JSON nesting a request body may have (the API's own bodies need 4)
MAX_JSON_DEPTH = 32
#: a request body must arrive within this many seconds once its headers did
BODY_TIMEOUT_S = 10.0
#: longest request target plus headers, bytes (h11 gets the same limit for an incomplete head)
MAX_HEADER_BYTES = 16384


# ============================================================================ what is echoed

_SURROGATE = re.compile("[\ud800-\udfff]")


def safe_text(value: str, limit: int = ECHO_CHARS) -> str:
    """`value` cut to `limit` characters (with a note of how many were cut), lone surrogates
    replaced by U+FFFD, NUL by U+2400: always encodable as UTF-8 and storable."""
    cut = len(value) - limit
    text = value[:limit] if cut > 0 else value
    text = _SURROGATE.sub("\ufffd", text).replace("\x00", "\u2400")
    return f"{text}... ({cut} more characters)" if cut > 0 else text


def safe_jsonable(value: Any, depth: int = ECHO_DEPTH) -> Any:
    """A bounded, JSON-safe copy of `value`: strings through `safe_text`, at most `ECHO_ITEMS`
    items per list/object, `depth` levels, non-finite floats and other types as short strings."""
    if isinstance(value, str):
        return safe_text(value)
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value if abs(value) < 2**63 else f"<an integer of {value.bit_length()} bits>"
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if depth <= 0:
        return "..."
    if isinstance(value, dict):
        items = list(value.items())
        out = {safe_text(str(k)): safe_jsonable(v, depth - 1) for k, v in items[:ECHO_ITEMS]}
        if len(items) > ECHO_ITEMS:
            out["..."] = f"{len(items) - ECHO_ITEMS} more keys"
        return out
    if isinstance(value, (list, tuple)):
        out_list = [safe_jsonable(v, depth - 1) for v in value[:ECHO_ITEMS]]
        if len(value) > ECHO_ITEMS:
            out_list.append(f"... {len(value) - ECHO_ITEMS} more items")
        return out_list
    if isinstance(value, (bytes, bytearray)):
        return safe_text(bytes(value[: ECHO_CHARS * 4]).decode("utf-8", "replace"))
    return safe_text(repr(value))


class SafeJSONResponse(JSONResponse):
    """JSONResponse that renders any Python str: a lone surrogate (which UTF-8 cannot encode)
    is written as its JSON escape `\\udXXX` instead of failing with a 500."""

    def render(self, content: Any) -> bytes:
        text = json.dumps(content, ensure_ascii=False, allow_nan=False, indent=None,
                          separators=(",", ":"))
        return text.encode("utf-8", "backslashreplace")


# ============================================================================ refusals

class Refuser(Protocol):
    """Records a refusal in the history (`server.controller.Controller.refuse`)."""

    def refuse(self, kind: str, *, client: str, status_code: int, message: str,
               request: dict[str, Any] | None = None) -> None: ...


@dataclass(frozen=True)
class Refusal:
    """A request refused before any route saw it."""

    status_code: int
    message: str
    headers: tuple[tuple[str, str], ...] = ()


def _header(scope: Scope, name: bytes) -> str | None:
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


async def _answer(scope: Scope, send: Send, refusal: Refusal,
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


# ============================================================================ header size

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
                await _answer(scope, send, Refusal(
                    431, f"request target and headers over {self.max_bytes} bytes",
                    (("connection", "close"),)), None)
                return
        await self.app(scope, receive, send)


# ============================================================================ Host

def host_allowed(host_header: str | None, allowed: Iterable[str]) -> bool:
    """True when the `Host` header (`name[:port]`, `[v6]:port`) names one of `allowed`
    (exact names, case-insensitive; `*.example.org` for subdomains; `*` for any)."""
    if not host_header:
        return False
    host = host_header.strip().lower()
    if host.startswith("["):
        host = host[1:].split("]", 1)[0]
    elif host.count(":") == 1:
        host = host.split(":", 1)[0]
    host = host.rstrip(".")
    for pattern in allowed:
        pattern = pattern.strip().lower().rstrip(".")
        if pattern == "*" or pattern == host:
            return True
        if pattern.startswith("*.") and host.endswith(pattern[1:]):
            return True
    return False


def served_hosts(bind_host: str, extra: Iterable[str]) -> list[str]:
    """The host names the API answers to: loopback names, the bound address when it is a
    concrete one (not 0.0.0.0 / ::), and `extra` (ICPG_ALLOWED_HOSTS)."""
    names = list(LOOPBACK_HOSTS)
    if bind_host not in ("0.0.0.0", "::", ""):
        names.append(bind_host)
    names.extend(extra)
    return names


class HostGuard:
    """Refuses a request whose `Host` header is not one of `allowed` (400; websocket: 403)."""

    def __init__(self, app: ASGIApp, *, allowed: list[str], refuser: RefusalRecorder | None = None) -> None:
        self.app, self.allowed, self.refuser = app, allowed, refuser

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            host = _header(scope, b"host")
            if not host_allowed(host, self.allowed):
                shown = safe_text(host, 80) if host else "(none)"
                await _answer(scope, send, Refusal(
                    400, f"Host {shown!r} is not served here; add it to ICPG_ALLOWED_HOSTS "
                         "(loopback names and the bound address are always served)"), self.refuser)
                return
        await self.app(scope, receive, send)


# ============================================================================ Origin

def origin_allowed(origin: str, scope: Scope, listed: Iterable[str]) -> bool:
    """True when `origin` is listed (ICPG_CORS_ORIGINS; `*` lists any) or is this server's own
    origin (scheme and Host of the request: pages served by the API itself, e.g. /docs)."""
    origin = origin.strip().rstrip("/").lower()
    for entry in listed:
        if entry == "*" or entry.strip().rstrip("/").lower() == origin:
            return True
    host = _header(scope, b"host")
    if not host:
        return False
    scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"), scope.get("scheme", "http"))
    return origin == f"{scheme}://{host.strip().lower()}"


class OriginGuard:
    """Refuses a state-changing call or websocket handshake from a foreign `Origin` (403).
    Requests without `Origin` (curl, the Python client, servers) pass: the token guards them."""

    def __init__(self, app: ASGIApp, *, listed: list[str], refuser: RefusalRecorder | None = None) -> None:
        self.app, self.listed, self.refuser = app, listed, refuser

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        checked = scope["type"] == "websocket" or (
            scope["type"] == "http" and scope.get("method") in STATE_CHANGING)
        if checked:
            origin = _header(scope, b"origin")
            if origin is not None and not origin_allowed(origin, scope, self.listed):
                await _answer(scope, send, Refusal(
                    403, f"Origin {safe_text(origin, 80)!r} may not call this: a browser page may "
                         "change state or open the stream only from an origin listed in "
                         "ICPG_CORS_ORIGINS"), self.refuser)
                return
        await self.app(scope, receive, send)


# ============================================================================ the body

class BodyTooLarge(HTTPException):
    """Raised from `receive` once a streamed body passes the limit (413)."""


def _media_type(content_type: str | None) -> str | None:
    return None if content_type is None else content_type.split(";", 1)[0].strip().lower()


def _is_json(media: str | None) -> bool:
    return media == "application/json" or (media is not None and media.startswith("application/")
                                           and media.endswith("+json"))


def check_json_strings(value: Any, max_depth: int = MAX_JSON_DEPTH) -> str | None:
    """Why a parsed JSON body is refused (a lone surrogate or NUL in a string or key, nesting
    deeper than `max_depth`), naming where; None when it is fine."""
    stack: list[tuple[Any, str, int]] = [(value, "body", 0)]
    while stack:
        item, where, depth = stack.pop()
        if depth > max_depth:
            return f"{where}: JSON nested deeper than {max_depth} levels"
        if isinstance(item, str):
            problem = _string_problem(item)
            if problem:
                return f"{where}: {problem}"
        elif isinstance(item, dict):
            for key, sub in item.items():
                problem = _string_problem(key)
                if problem:
                    return f"{where}: key {problem}"
                stack.append((sub, f"{where}.{safe_text(key, 40)}", depth + 1))
        elif isinstance(item, list):
            stack.extend((sub, f"{where}.{i}", depth + 1) for i, sub in enumerate(item))
    return None


def _string_problem(text: str) -> str | None:
    if "\x00" in text:
        return "strings may not contain NUL (U+0000)"
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        return (f"strings must be valid Unicode: lone surrogate U+{ord(text[exc.start]):04X} "
                f"at character {exc.start}")
    return None


def check_body(body: bytes) -> str | None:
    """Why a state-changing call's (non-empty) body is refused before JSON validation: not
    UTF-8, lone surrogates or NUL in its strings, too deep; None when it may go on (a body that
    is not JSON at all is left to the route's validation, which names the error)."""
    if b"\x00" in body:
        return (f"body: a NUL byte at byte {body.index(0)}; send UTF-8 JSON (UTF-16 and UTF-32 "
                "are not accepted, and JSON text holds no raw NUL)")
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        return f"body: not valid UTF-8 (byte {exc.start}: {body[exc.start:exc.start + 1]!r}); send UTF-8 JSON"
    try:
        value = json.loads(text)
    except RecursionError:
        return f"body: JSON nested deeper than {MAX_JSON_DEPTH} levels"
    except ValueError:
        return None
    return check_json_strings(value)


class BodyGuard:
    """Bounds, types and checks request bodies (see the module docstring). `max_bytes` is the
    largest body (bytes); `refuser` records refusals of state-changing calls."""

    def __init__(self, app: ASGIApp, *, max_bytes: int, refuser: RefusalRecorder | None = None,
                 timeout_s: float = BODY_TIMEOUT_S) -> None:
        self.app, self.max_bytes, self.refuser, self.timeout_s = app, max_bytes, refuser, timeout_s

    def _too_large(self) -> Refusal:
        return Refusal(413, f"request body over {self.max_bytes} bytes (ICPG_MAX_BODY_BYTES); "
                            "the API's bodies are small JSON documents",
                       (("connection", "close"),))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length_header = _header(scope, b"content-length")
        try:
            length = int(length_header) if length_header is not None else None
        except ValueError:
            length = None
        if length is not None and length > self.max_bytes:
            await _answer(scope, send, self._too_large(), self.refuser)
            return
        if scope.get("method") in STATE_CHANGING:
            await self._state_changing(scope, receive, send, length)
        else:
            await self._counted(scope, receive, send)

    async def _state_changing(self, scope: Scope, receive: Receive, send: Send,
                              length: int | None) -> None:
        media = _media_type(_header(scope, b"content-type"))
        has_body = (length or 0) > 0 or _header(scope, b"transfer-encoding") is not None
        if (media is not None or has_body) and not _is_json(media):
            shown = "none" if media is None else repr(safe_text(media, 60))
            await _answer(scope, send, Refusal(
                415, f"state-changing calls need Content-Type: application/json (got {shown}); "
                     "a call without a body may send none", (("connection", "close"),)),
                self.refuser)
            return
        try:
            body, disconnect = await asyncio.wait_for(self._read(receive), self.timeout_s)
        except BodyTooLarge:
            await _answer(scope, send, self._too_large(), self.refuser)
            return
        except asyncio.TimeoutError:
            await _answer(scope, send, Refusal(
                408, f"request body not received within {self.timeout_s:g} s",
                (("connection", "close"),)), self.refuser)
            return
        if disconnect:
            return
        problem = check_body(body) if body else None
        if problem:
            await _answer(scope, send, Refusal(422, problem), self.refuser)
            return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _read(self, receive: Receive) -> tuple[bytes, bool]:
        """The whole body (at most max_bytes, else BodyTooLarge) and whether the client left."""
        chunks, total = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return b"", True
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > self.max_bytes:
                raise BodyTooLarge(413)
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks), False

    async def _counted(self, scope: Scope, receive: Receive, send: Send) -> None:
        total, over, started = 0, False, False

        async def counted_receive() -> Message:
            nonlocal total, over
            message = await receive()
            if message["type"] == "http.request":
                total += len(message.get("body", b""))
                if total > self.max_bytes:
                    over = True
                    raise BodyTooLarge(413)
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if over:
                return
            started = True
            await send(message)

        try:
            await self.app(scope, counted_receive, guarded_send)
        except Exception:
            if not over:
                raise
        if over and not started:
            await _answer(scope, send, self._too_large(), self.refuser)


# ============================================================================ exposure

def is_loopback(host: str) -> bool:
    """True for loopback addresses and `localhost`."""
    if host.strip().lower().rstrip(".") == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def exposure_warnings(settings: Any) -> list[str]:
    """What about these settings exposes the robot more than it should (one line each): a
    non-loopback bind without ICPG_TOKEN, `*` in ICPG_ALLOWED_HOSTS or ICPG_CORS_ORIGINS."""
    warnings = []
    if not is_loopback(settings.host) and not settings.token:
        warnings.append(
            f"the API listens on {settings.host} (not loopback) without ICPG_TOKEN: anyone who "
            f"can reach port {settings.port} can command the robot; set ICPG_TOKEN")
    if "*" in getattr(settings, "allowed_hosts", []):
        warnings.append("ICPG_ALLOWED_HOSTS contains '*': the Host check (against DNS "
                        "rebinding) is off")
    if "*" in settings.cors_origins:
        warnings.append("ICPG_CORS_ORIGINS contains '*': any web page may call the API and "
                        "open the stream from a visitor's browser")
    return warnings


# ============================================================================ logging floods

class RateLimitFilter(logging.Filter):
    """Lets a message template through at most once per `interval_s`; the next one that passes
    notes how many were dropped in between. Attach to the loggers a flood would fill."""

    def __init__(self, interval_s: float = 10.0) -> None:
        super().__init__()
        self.interval_s = interval_s
        self._last: dict[tuple[str, str], float] = {}
        self._dropped: dict[tuple[str, str], int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg)[:200])
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._dropped[key] = self._dropped.get(key, 0) + 1
            return False
        if len(self._last) > 1000:                      # bounded, whatever the flood logs
            self._last.clear()
            self._dropped.clear()
        self._last[key] = now
        dropped = self._dropped.pop(key, 0)
        if dropped:
            record.msg = f"{record.msg} [{dropped} similar message(s) in the last " \
                         f"{now - last:.0f} s not logged]"
        return True


#: loggers that log once per connection or bad request (accept failures, invalid HTTP,
#: concurrency limit, this module's connection-cap lines)
FLOOD_LOGGERS = ("asyncio", "uvicorn.error", "icpg.security")


def install_flood_filters(interval_s: float = 10.0) -> None:
    """Attach one `RateLimitFilter` to each of FLOOD_LOGGERS (idempotent)."""
    for name in FLOOD_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RateLimitFilter) for f in logger.filters):
            logger.addFilter(RateLimitFilter(interval_s))


# ============================================================================ connections

@dataclass(frozen=True)
class ConnectionLimits:
    """At most `max_connections` at once (HTTP and websocket); an HTTP connection with no
    request in flight for `idle_timeout_s` s is closed."""

    max_connections: int
    idle_timeout_s: float


_BUSY_BODY = b'{"detail":"too many connections busy at once; try again in a moment"}'
_BUSY_503 = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n"
             b"connection: close\r\ncontent-length: %d\r\n\r\n%s" % (len(_BUSY_BODY), _BUSY_BODY))


def capped_protocol(limits: ConnectionLimits) -> type:
    """uvicorn's h11 HTTP protocol with the connection cap and idle timeout of `limits`
    (pass as `uvicorn.Config(http=...)`)."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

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


def stalling_websocket_protocol(stall_timeout_s: float) -> type:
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
    from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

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


def connection_cap(max_connections: int, reserve: int = 64) -> int:
    """`max_connections`, lowered to what the open-file limit leaves (minus `reserve` files for
    the database, logs and the console), so accept() never fails for want of descriptors."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    except (ImportError, OSError, ValueError):
        return max_connections
    if soft == resource.RLIM_INFINITY:
        return max_connections
    return max(1, min(max_connections, soft - reserve))
