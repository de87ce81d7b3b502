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
        if accepted:
            what = _accepted_words(kind, request, event.get("new") or {}, message)
        else:
            asked = _asked_words(kind, request)
            what = f"refused{': ' + asked if asked else ''}: {message}" if message else "refused"
        return cls(ts=float(event.get("ts") or time.time()), who=words.who(event.get("client", "")),
                   what=what, accepted=accepted,
                   status_code=None if accepted else event.get("status_code"))

    def markdown(self) -> str:
        mark = "&#x2716;" if not self.accepted else "&#x2714;"
        code = f" <small>({self.status_code})</small>" if self.status_code else ""
        return f"{mark} `{words.clock(self.ts)}` **{words.escape_markdown(self.who)}**: {words.escape_markdown(self.what)}{code}"




def _period(value: object) -> str:
    try:
        return f"{float(value):g} s"
    except (TypeError, ValueError):
        return str(value)


def _asked_words(kind: str, request: Event) -> str:
    if kind == "command":
        parts = []
        if request.get("motion") is not None:
            parts.append(words.display_name(str(request["motion"])))
        if request.get("period") is not None:
            parts.append(f"period {_period(request['period'])}")
        return ", ".join(parts)
    if kind == "mode" and "gamma" in request:
        try:
            return words.mode_text(float(request["gamma"]))
        except (TypeError, ValueError):
            return f"gamma {request['gamma']}"
    return {"hold": "stop", "resume": "resume", "program": "start a program",
            "program_cancel": "end the program", "auth": "a change without the token",
            "console": "open the console"}.get(kind, kind)


def _accepted_words(kind: str, request: Event, new: Event, message: str) -> str:
    if kind == "command":
        motion = new.get("motion") or request.get("motion")
        period = new.get("period", request.get("period"))
        name = words.display_name(str(motion)) if motion else "the motion"
        if new.get("held"):
            return f"changed what Resume will play: {name}" + (
                f" at {_period(period)}" if period is not None else "") + " (the arm stays stopped)"
        return f"{name}" + (f" at {_period(period)}" if period is not None else "")
    if kind == "mode":
        gamma = new.get("gamma", request.get("gamma"))
        try:
            return words.mode_text(float(gamma))
        except (TypeError, ValueError):
            return message or "mode changed"
    if kind == "hold":
        return "stopped (the arm holds its posture)"
    if kind == "resume":
        return "resumed"
    if kind == "program":
        sets = request.get("sets")
        if isinstance(sets, list):
            return f"started {len(sets)} set{'s' if len(sets) != 1 else ''}"
        return "started the rehabilitation program"
    if kind == "program_step":
        motion = request.get("motion")
        step = request.get("index")
        where = "" if step is None else f" {int(step) + 1}"
        name = words.display_name(str(motion)) if motion else "next step"
        period = request.get("period")
        set_index = request.get("set_index")
        if isinstance(set_index, int):
            return f"set {set_index + 1}: {name}" + (f" at {_period(period)}"
                                                     if period is not None else "")
        if motion == "rest":
            return "rest"
        return f"program step{where}: {name}" + (f" at {_period(period)}" if period is not None
                                                 else "")
    if kind == "program_cancel":
        reason = str(request.get("reason") or "")
        return "ended the program" + (f" ({reason})" if reason and "client" not in reason else "")
    if kind == "program_end":
        return "the program finished"
    if kind == "stop":
        return "the service stopped"
    if kind == "start":
        return "the service started"
    return message or kind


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
