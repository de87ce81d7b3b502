"""The part of `Controller.state()` the console shows, read in one place.

`StateView.from_state(state, program_status)` is the only code that knows the keys of the state
dict (what `GET /api/state` returns) and of `Controller.program_status()`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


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
    converged: bool | None = None
    lyapunov: float | None = None
    converged_threshold: float | None = None
    timing: dict[str, Any] = field(default_factory=dict)
    program: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_state(cls, state: dict[str, Any], program_status: dict[str, Any]) -> "StateView":
        """Read a `Controller.state()` dict and a `Controller.program_status()` dict."""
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
            converged=state.get("converged"),
            lyapunov=state.get("lyapunov"),
            converged_threshold=state.get("converged_threshold"),
            timing=dict(state.get("loop") or {}),
            program=program_view(program_status),
        )


def program_view(status: dict[str, Any]) -> dict[str, Any]:
    """What the page shows of a program, from a `Controller.program_status()` dict.

    Returns {"state": "none" | "running" | "finished" | "cancelled", "active": bool,
    "fraction": 0..1 (elapsed over the last entry's start time), "text": one markdown line}.
    """
    state = str(status.get("state", "none"))
    entries = list(status.get("entries") or [])
    elapsed = float(status.get("elapsed") or 0.0)
    total = float(entries[-1]["t"]) if entries else 0.0
    fraction = min(1.0, elapsed / total) if total > 0 else (1.0 if state == "finished" else 0.0)
    applied = int(status.get("next_index") or 0)
    text = ""
    if state == "running":
        current = entries[applied - 1] if 0 < applied <= len(entries) else None
        now = "" if current is None else f": {_entry_text(current)}"
        nxt = status.get("next_t")
        then = "" if nxt is None else f"; next change at {float(nxt):.0f} s"
        text = (f"Program step {applied} of {len(entries)}{now} · {elapsed:.0f} / {total:.0f} s"
                f"{then}")
    elif state == "finished":
        text = f"Program finished ({len(entries)} steps)."
    elif state == "cancelled":
        text = f"Program cancelled after {applied} of {len(entries)} steps."
    return {"state": state, "active": state == "running", "fraction": fraction, "text": text}


def _entry_text(entry: dict[str, Any]) -> str:
    name = str(entry.get("motion", "")).replace("_", " ")
    period = entry.get("period")
    return name if period is None else f"{name} at {float(period):g} s"
