"""What the API echoes back or stores of a caller's input: bounded, JSON-safe copies.

Anything echoed back or stored (`safe_text`, `safe_jsonable`) is cut to `ECHO_CHARS`
characters per string, `ECHO_ITEMS` items per list or object and `ECHO_DEPTH` levels; lone
surrogates become U+FFFD. `SafeJSONResponse` renders any str (lone surrogates as `\\uXXXX`).
"""

from __future__ import annotations

import json
import math
import re
from pydantic import JsonValue as JSONValue  # a JSON document, as json.loads returns it
from starlette.responses import JSONResponse

#: most characters of one string echoed back or stored; more is cut with a note
ECHO_CHARS = 200
#: most items of one list or object echoed back or stored
ECHO_ITEMS = 20
#: deepest nesting echoed back or stored
ECHO_DEPTH = 6

_SURROGATE = re.compile("[\ud800-\udfff]")


def safe_text(value: str, limit: int = ECHO_CHARS) -> str:
    """`value` cut to `limit` characters (with a note of how many were cut), lone surrogates
    replaced by U+FFFD, NUL by U+2400: always encodable as UTF-8 and storable."""
    cut = len(value) - limit
    text = value[:limit] if cut > 0 else value
    text = _SURROGATE.sub("\ufffd", text).replace("\x00", "\u2400")
    return f"{text}... ({cut} more characters)" if cut > 0 else text


def safe_jsonable(value: object, depth: int = ECHO_DEPTH) -> JSONValue:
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
        out: dict[str, JSONValue] = {safe_text(str(k)): safe_jsonable(v, depth - 1)
                                     for k, v in items[:ECHO_ITEMS]}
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

    def render(self, content: object) -> bytes:
        text = json.dumps(content, ensure_ascii=False, allow_nan=False, indent=None,
                          separators=(",", ":"))
        return text.encode("utf-8", "backslashreplace")
