"""The body guard: how large, of what type and how well formed a request body must be, and how
soon it must arrive, before any route reads it.

`BodyGuard`: a body over `ICPG_MAX_BODY_BYTES` is refused with 413 before it is read whole
(from `Content-Length` at once, else while the bytes stream in); a state-changing call with a
body needs `Content-Type: application/json` (415); its body must be UTF-8 JSON whose strings
hold no lone surrogate and no NUL, nested at most `MAX_JSON_DEPTH` deep (422); it must arrive
within `BODY_TIMEOUT_S` (408).
"""

from __future__ import annotations

import asyncio
import json

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.security.echo import JSONValue, safe_text
from server.security.refusals import (STATE_CHANGING, Refusal, RefusalRecorder, answer,
                                      header_value)

#: deepest JSON nesting a request body may have (the API's own bodies need 4)
MAX_JSON_DEPTH = 32
#: a request body must arrive within this many seconds once its headers did
BODY_TIMEOUT_S = 10.0


class BodyTooLarge(HTTPException):
    """Raised from `receive` once a streamed body passes the limit (413)."""


def _media_type(content_type: str | None) -> str | None:
    return None if content_type is None else content_type.split(";", 1)[0].strip().lower()


def _is_json(media: str | None) -> bool:
    return media == "application/json" or (media is not None and media.startswith("application/")
                                           and media.endswith("+json"))


def check_json_strings(value: JSONValue, max_depth: int = MAX_JSON_DEPTH) -> str | None:
    """Why a parsed JSON body is refused (a lone surrogate or NUL in a string or key, nesting
    deeper than `max_depth`), naming where; None when it is fine."""
    stack: list[tuple[JSONValue, str, int]] = [(value, "body", 0)]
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
        length_header = header_value(scope, b"content-length")
        try:
            length = int(length_header) if length_header is not None else None
        except ValueError:
            length = None
        if length is not None and length > self.max_bytes:
            await answer(scope, send, self._too_large(), self.refuser)
            return
        if scope.get("method") in STATE_CHANGING:
            await self._state_changing(scope, receive, send, length)
        else:
            await self._counted(scope, receive, send)

    async def _state_changing(self, scope: Scope, receive: Receive, send: Send,
                              length: int | None) -> None:
        media = _media_type(header_value(scope, b"content-type"))
        has_body = (length or 0) > 0 or header_value(scope, b"transfer-encoding") is not None
        if (media is not None or has_body) and not _is_json(media):
            shown = "none" if media is None else repr(safe_text(media, 60))
            await answer(scope, send, Refusal(
                415, f"state-changing calls need Content-Type: application/json (got {shown}); "
                     "a call without a body may send none", (("connection", "close"),)),
                self.refuser)
            return
        try:
            async with asyncio.timeout(self.timeout_s):   # no task of its own, unlike wait_for
                body, disconnect = await self._read(receive)
        except BodyTooLarge:
            await answer(scope, send, self._too_large(), self.refuser)
            return
        except asyncio.TimeoutError:
            await answer(scope, send, Refusal(
                408, f"request body not received within {self.timeout_s:g} s",
                (("connection", "close"),)), self.refuser)
            return
        if disconnect:
            return
        problem = check_body(body) if body else None
        if problem:
            await answer(scope, send, Refusal(422, problem), self.refuser)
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
            await answer(scope, send, self._too_large(), self.refuser)

