"""The event feed: every change and every refusal, from any tab, REST or the program, with who,
when and what, newest first.

`FeedItem.from_event(event)` reads one controller event (the dict `Controller.add_listener`
passes: kind, accepted, status_code, client, message, request, new, ts); `Feed` keeps the last
`size` items and renders them as markdown.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from server.event_words import event_words
from web import words

#: A controller event, or the part of it a line reads (request, new): JSON-like values by key.
Event = Mapping[str, object]


@dataclass(frozen=True)
class FeedItem:
    """One line of the feed. ts: unix s; who: short words; what: what happened or was asked;
    accepted: False for a refusal (status_code then says why, HTTP-style)."""

    ts: float
    who: str
    what: str
    accepted: bool
    status_code: int | None = None

    @classmethod
    def from_event(cls, event: Event) -> "FeedItem":
        """A feed line from a controller event."""
        accepted = bool(event.get("accepted", True))
        kind = str(event.get("kind", ""))
        request = event.get("request") or {}
        message = str(event.get("message") or "")
        what = event_words(kind, accepted, request, event.get("new") or {}, message)
        return cls(ts=float(event.get("ts") or time.time()), who=words.who(event.get("client", "")),
                   what=what, accepted=accepted,
                   status_code=None if accepted else event.get("status_code"))

    def markdown(self) -> str:
        mark = "&#x2716;" if not self.accepted else "&#x2714;"
        code = f" <small>({self.status_code})</small>" if self.status_code else ""
        return f"{mark} `{words.clock(self.ts)}` **{words.escape_markdown(self.who)}**: {words.escape_markdown(self.what)}{code}"




class Feed:
    """The last `size` feed items (thread-safe), newest first, with a version number that grows
    on every change (so the page is redrawn only when something happened)."""

    def __init__(self, size: int = 10) -> None:
        self._items: deque[FeedItem] = deque(maxlen=size)
        self._lock = threading.Lock()
        self.version = 0

    def add(self, item: FeedItem) -> None:
        with self._lock:
            self._items.appendleft(item)
            self.version += 1

    def items(self) -> list[FeedItem]:
        with self._lock:
            return list(self._items)

    def markdown(self) -> str:
        items = self.items()
        if not items:
            return "<small>Nothing happened yet.</small>"
        return "  \n".join(item.markdown() for item in items)
