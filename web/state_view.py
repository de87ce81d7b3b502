"""The part of `Controller.state()` the console shows, read in one place.

`StateView.from_state(state, program_status)` is the only code that knows the keys of the state
(what `GET /api/state` returns) and of `Controller.program_status()`; both may be mappings or
pydantic models (read through `model_dump()`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TypedDict

from pydantic import BaseModel

#: What `Controller.state()` or `program_status()` answers: a pydantic model or its dict.
Record = BaseModel | Mapping[str, object] | None


class ProgramView(TypedDict):
    """What the page shows of a program (see `program_view`)."""

    state: str
    active: bool
    fraction: float
    text: str
    #: a program of sets (its text in sets and repetitions), not a timeline
    sets: bool


@dataclass(frozen=True)
class StateView:
    """What the page shows of the service's state. Times in s.

    motion: library name of the motion commanded; while held, the motion held from (the one
        `resume` returns to). period: s, None for a posture (while held: the resume period).
    gamma: phase gain (0 = AS mode, > 0 = AOS). held: the reference holds a posture.
    converged: Lyapunov value below the service's threshold. lyapunov: that value.
    converged_threshold: the threshold. timing: loop timing statistics (`LoopTiming.as_dict`).
    program: see `program_view`.
    """

    motion: str
    period: float | None
    gamma: float
    held: bool
    #: the station's state: still | moving | stopped | settling | fault (docs/safety.md)
    station: str = "moving"
    #: whether Resume has something to continue (a stop, or a restart that interrupted it)
    resumable: bool = False
    converged: bool | None = None
    lyapunov: float | None = None
    converged_threshold: float | None = None
    timing: dict[str, float] = field(default_factory=dict)
    program: ProgramView = field(default_factory=lambda: ProgramView(
        state="none", active=False, fraction=0.0, text="", sets=False))

    @classmethod
    def from_state(cls, state: Record, program_status: Record) -> "StateView":
        """Read a `Controller.state()` and a `Controller.program_status()` (mappings or models)."""
        state, program_status = as_mapping(state), as_mapping(program_status)
        held = bool(state["held"])
        motion = state["motion"]
        period = state["period"]
        if held and state.get("resume_motion") is not None:
            motion, period = state["resume_motion"], state.get("resume_period")
        return cls(
            motion=str(motion),
            period=None if period is None else float(period),
            gamma=float(state["gamma"]),
            held=held,
            station=str(state.get("station") or ("stopped" if held else "moving")),
            resumable=held and state.get("resume_motion") is not None,
            converged=state.get("converged"),
            lyapunov=state.get("lyapunov"),
            converged_threshold=state.get("converged_threshold"),
            timing=dict(state.get("loop") or {}),
            program=program_view(program_status),
        )


def as_mapping(value: Record) -> dict:
    """A dict from a mapping or a pydantic model (JSON-like values; {} for None)."""
    if hasattr(value, "model_dump"):
        return value.model_dump()
    return dict(value or {})


def program_view(status: Record) -> ProgramView:
    """What the page shows of a program, from a `Controller.program_status()`.

    Returns {"state": "none" | "running" | "paused" | "finished" | "cancelled",
    "active": bool (running or paused: a command would end it), "fraction": 0..1 (elapsed over
    the last entry's start time), "text": one markdown line}.
    """
    status = as_mapping(status)
    state = str(status.get("state", "none"))
    entries = list(status.get("entries") or [])
    elapsed = float(status.get("elapsed") or 0.0)
    total = float(entries[-1]["t"]) if entries else 0.0
    fraction = min(1.0, elapsed / total) if total > 0 else (1.0 if state == "finished" else 0.0)
    applied = int(status.get("next_index") or 0)
    text = ""
    progress = status.get("progress")
    if isinstance(progress, Mapping):
        # a program of sets: in sets and repetitions, the runtime's count
        sets = int(progress.get("sets") or 1)
        number, rep, planned = (progress.get(k) for k in ("set", "repetition", "repetitions"))
        if number is not None:
            done = (int(rep) - 1) / int(planned) if rep is not None and planned else 0.0
            fraction = min(1.0, (int(number) - 1 + done) / sets)
        text = str(progress.get("text") or "")
    elif state in ("running", "paused"):
        current = entries[applied - 1] if 0 < applied <= len(entries) else None
        now = "" if current is None else f": {_entry_text(current)}"
        nxt = status.get("next_t")
        then = "" if nxt is None else f"; next change at {float(nxt):.0f} s"
        text = (f"Program step {applied} of {len(entries)}{now} · {elapsed:.0f} / {total:.0f} s"
                f"{then}")
        if state == "paused":
            text = f"**Program paused** (Resume continues it) · {text}"
    elif state == "finished":
        text = f"Program finished ({len(entries)} steps)."
    elif state == "cancelled":
        text = f"Program cancelled after {applied} of {len(entries)} steps."
    return {"state": state, "active": state in ("running", "paused"), "fraction": fraction,
            "text": text, "sets": isinstance(progress, Mapping)}


def _entry_text(entry: dict) -> str:
    name = str(entry.get("motion", "")).replace("_", " ")
    period = entry.get("period")
    return name if period is None else f"{name} at {float(period):g} s"
