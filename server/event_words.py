"""A history event in a therapist's words: what was done ("stopped (the arm holds its
posture)", "set 2: vertical circle at 6 s", "rest") or what was asked and refused.

One wording for every place a person reads the history: the console's feed
(`web.feed.FeedItem`) and a session report's "What happened" table
(`server.therapy.report.pages.SessionEvent`). Pure functions of an event's kind, request, new
setpoint and message (JSON-like values).
"""

from __future__ import annotations

from collections.abc import Mapping

#: An event's request or new setpoint: JSON-like values by key.
Event = Mapping[str, object]

#: the follow modes in words (gamma 0: the timing; gamma > 0: the shape)
FOLLOW_SHAPE = "follow the shape"
FOLLOW_TIMING = "follow the timing"


def display_name(name: str) -> str:
    """How a library name is shown: `vertical_circle` -> `vertical circle`."""
    return name.replace("_", " ")


def mode_text(gamma: float) -> str:
    return FOLLOW_TIMING if gamma == 0 else FOLLOW_SHAPE


def duration_text(seconds: float) -> str:
    """A duration as m:ss ("0:12", "3:05"), h:mm:ss from an hour on ("1:02:03")."""
    whole = int(round(max(0.0, float(seconds))))
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def event_words(kind: str, accepted: bool, request: Event, new: Event, message: str) -> str:
    """One event in words: what was done, or "refused: <what was asked>: <why>"."""
    if accepted:
        return accepted_words(kind, request, new, message)
    asked = asked_words(kind, request)
    return f"refused{': ' + asked if asked else ''}: {message}" if message else "refused"


def _period(value: object) -> str:
    try:
        return f"{float(value):g} s"
    except (TypeError, ValueError):
        return str(value)


def asked_words(kind: str, request: Event) -> str:
    if kind == "command":
        parts = []
        if request.get("motion") is not None:
            parts.append(display_name(str(request["motion"])))
        if request.get("period") is not None:
            parts.append(f"period {_period(request['period'])}")
        return ", ".join(parts)
    if kind == "mode" and "gamma" in request:
        try:
            return mode_text(float(request["gamma"]))
        except (TypeError, ValueError):
            return f"gamma {request['gamma']}"
    return {"hold": "stop", "resume": "resume", "program": "start a program",
            "program_cancel": "end the program", "auth": "a change without the token",
            "console": "open the console"}.get(kind, kind)


def accepted_words(kind: str, request: Event, new: Event, message: str) -> str:
    if kind == "command":
        motion = new.get("motion") or request.get("motion")
        period = new.get("period", request.get("period"))
        name = display_name(str(motion)) if motion else "the motion"
        if new.get("held"):
            return f"changed what Resume will play: {name}" + (
                f" at {_period(period)}" if period is not None else "") + " (the arm stays stopped)"
        return f"{name}" + (f" at {_period(period)}" if period is not None else "")
    if kind == "mode":
        gamma = new.get("gamma", request.get("gamma"))
        try:
            return mode_text(float(gamma))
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
        name = display_name(str(motion)) if motion else "next step"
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


__all__ = ["FOLLOW_SHAPE", "FOLLOW_TIMING", "accepted_words", "asked_words", "display_name",
           "duration_text", "event_words", "mode_text"]
