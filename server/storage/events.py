"""The history's record type and the rules that make any value safe to store and to page.

A stored row can never break a page: every string is cleaned (lone UTF-16 surrogates and NUL
become U+FFFD, the replacement character) and cut to a documented length, and every JSON column
holds cleaned values whose JSON text is at most `MAX_JSON_CHARS` characters. The same cleaning runs
again when a row is read, so rows written by older code (the pre-Alembic `server/history.py`
stored a lone surrogate escaped in JSON, which made every page holding it answer 500) page too.

Limits (characters, not bytes; a character is at most 4 bytes of UTF-8):

    kind     MAX_KIND_CHARS     64
    client   MAX_CLIENT_CHARS   256
    message  MAX_MESSAGE_CHARS  2,000
    request, changed, previous, new: each at most MAX_JSON_CHARS = 8,192 characters of JSON

A JSON value longer than that is replaced by a marker of the same JSON type: an object becomes
`{"truncated": true, "chars": <original length>, "head": "<the first 1,024 characters>"}`, a list
keeps its first items (each cut to MAX_ITEM_CHARS = 256) up to the limit. Nesting deeper than
MAX_DEPTH = 16 levels is stored as the string "...".
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypedDict

from pydantic import JsonValue

from server.storage.models import dump_json_text

if TYPE_CHECKING:
    from sqlalchemy.engine import RowMapping

MAX_KIND_CHARS = 64
MAX_CLIENT_CHARS = 256
MAX_MESSAGE_CHARS = 2000
MAX_JSON_CHARS = 8192
MAX_ITEM_CHARS = 256
MAX_DEPTH = 16
#: characters of the original JSON kept in a truncated object's "head"
HEAD_CHARS = 1024
REPLACEMENT = "\ufffd"

_UNSAFE = re.compile("[\x00\ud800-\udfff]")


@dataclass
class Event:
    """One record of the session history.

    kind: command, mode, hold, resume, program, program_step, start, stop, auth, ...;
    accepted: whether it took effect; client: who and from where; message: one line;
    status_code: HTTP-style (200 accepted, 401/409/422/503 refused); request: what the client
    asked for (any JSON value); changed: names of the setpoint fields that changed;
    previous/new: the setpoint (motion, period, gamma, held) before/after; ts: unix time, s.
    """

    kind: str
    accepted: bool
    client: str
    message: str = ""
    status_code: int = 200
    request: object = field(default_factory=dict)      # any value: cleaned into JSON when stored
    changed: list[str] = field(default_factory=list)
    previous: dict[str, object] = field(default_factory=dict)
    new: dict[str, object] = field(default_factory=dict)
    ts: float = field(default_factory=time.time)

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def clean_text(value: object, limit: int | None = None) -> str:
    """`value` as a string without lone surrogates or NUL (each becomes U+FFFD), cut to `limit`
    characters (an ellipsis marks a cut)."""
    text = value if isinstance(value, str) else str(value)
    if _UNSAFE.search(text):
        # a well-formed surrogate pair (astral character given as two code units) is joined
        text = text.encode("utf-16", "surrogatepass").decode("utf-16", "replace")
        text = _UNSAFE.sub(REPLACEMENT, text)
    if limit is not None and len(text) > limit:
        text = text[: max(0, limit - 1)] + "\u2026"
    return text


def clean_value(value: object, depth: int = 0) -> JsonValue:
    """A JSON-safe copy of `value`: strings cleaned, dict keys made strings, tuples/sets made
    lists, non-finite floats made strings ("nan", "inf"), anything else `str()`-ed, nesting
    below MAX_DEPTH levels replaced by "..."."""
    if value is None or isinstance(value, bool) or isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, str):
        return clean_text(value)
    if depth >= MAX_DEPTH:
        return "..."
    if isinstance(value, dict):
        return {clean_text(k): clean_value(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [clean_value(v, depth + 1) for v in value]
    if hasattr(value, "tolist"):                      # numpy scalars and arrays
        return clean_value(value.tolist(), depth + 1)
    return clean_text(value)


def bounded_json(value: object, *, shape: type = object, limit: int = MAX_JSON_CHARS) -> JsonValue:
    """`value` cleaned, as a JSON value whose text is at most `limit` characters, keeping its
    JSON type for `shape` list or dict (see the module docstring for the markers)."""
    cleaned = clean_value(value)
    if shape is list and not isinstance(cleaned, list):
        cleaned = [] if cleaned is None else [cleaned]
    if shape is dict and not isinstance(cleaned, dict):
        cleaned = {} if cleaned is None else {"value": cleaned}
    text = dump_json_text(cleaned)
    if len(text) <= limit:
        return cleaned
    if isinstance(cleaned, list):
        kept: list[JsonValue] = []
        size = 2
        for item in cleaned:
            piece = clean_text(item if isinstance(item, str) else dump_json_text(item), MAX_ITEM_CHARS)
            piece_chars = len(json.dumps(piece, ensure_ascii=False))
            if size + piece_chars + 1 + 16 > limit:
                break
            kept.append(piece)
            size += piece_chars + 1
        kept.append(f"... {len(cleaned) - len(kept)} more")
        return kept
    return {"truncated": True, "chars": len(text), "head": text[:HEAD_CHARS]}


def stored_json(value: JsonValue, *, shape: type = object) -> JsonValue:
    """A JSON column's value as read, cleaned again (rows of older code), with the JSON type of
    `shape` list or dict: a value of another type comes back as [] (list) or {"value": ...}."""
    value = clean_value(value)
    if shape is list and not isinstance(value, list):
        return [] if value is None or isinstance(value, dict) else [value]
    if shape is dict and not isinstance(value, dict):
        return {} if value is None else {"value": value}
    return value


class HistoryItem(TypedDict):
    """One stored event as `History.page` and `History.between` give it (see `Event`)."""

    id: int
    ts: float
    station: str
    kind: str
    accepted: bool
    status_code: int
    client: str
    message: str
    request: JsonValue
    changed: list[str]
    previous: dict[str, JsonValue]
    new: dict[str, JsonValue]
    seq: int | None
    t: float | None


class HistoryPage(TypedDict):
    """What `History.page` gives: the matching rows' count and one page of them, newest first."""

    total: int
    offset: int
    limit: int
    items: list[HistoryItem]


def row_item(row: RowMapping) -> HistoryItem:
    """One stored row of `events` as a page item (every string cleaned, JSON parsed, as above)."""
    return {"id": int(row["id"]), "ts": float(row["ts"]), "station": clean_text(row["station"]),
            "kind": clean_text(row["kind"]), "accepted": bool(row["accepted"]),
            "status_code": int(row["status_code"]), "client": clean_text(row["client"]),
            "message": clean_text(row["message"]), "request": stored_json(row["request"]),
            "changed": [c if isinstance(c, str) else str(c)
                        for c in stored_json(row["changed"], shape=list)],
            "previous": stored_json(row["previous"], shape=dict),
            "new": stored_json(row["new"], shape=dict),
            "seq": None if row["seq"] is None else int(row["seq"]),
            "t": None if row["t"] is None else float(row["t"])}
