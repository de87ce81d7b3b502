"""A program's progress in a therapist's words: "Set 2 of 3 · repetition 4 of 5", "rest 8 s",
"stopped: press Resume or Space".

A pure function of the program's entries (`ProgramEntryResolved`, with their set numbers and
triggers) and what the runtime published (the entry being played, its cycles counted once the
arm is on the exercise's path, program time): the console and `GET /api/program` show the same
words, and the counter is the runtime's, the one the report counts with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from server.event_words import duration_text
from server.records import ProgramEntryResolved, SetsProgress

#: what the words of a stopped program end with (the console's line beside STOP words it its way)
STOPPED_WORDS = " · stopped: press Resume"


@dataclass(frozen=True)
class Published:
    """What the runtime published of a program (`server.runtime.reader.Snapshot`): its state,
    the next entry's index, program time (s), program time the current entry began (s), cycles
    counted in it (once settled), whether the arm is on its path, and the station's state."""

    state: str
    next_index: int
    elapsed: float
    mark: float
    cycles: float
    settled: bool
    station: str


def sets_progress(entries: Sequence[ProgramEntryResolved], now: Published) -> SetsProgress | None:
    """The progress of a program of sets (None for a timeline, whose entries name no set)."""
    numbered = [e.set_index for e in entries if e.set_index is not None]
    if not numbered:
        return None
    total = max(numbered) + 1
    index = now.next_index
    if now.state in ("finished", "cancelled", "none"):
        done = "all sets done" if now.state == "finished" else "the sets were ended"
        return SetsProgress(phase="finished" if now.state == "finished" else "ended",
                            sets=total, text=f"{total} set{'s' if total > 1 else ''}: {done}")
    current = entries[index - 1] if 0 < index <= len(entries) else None
    following = entries[index] if index < len(entries) else None
    stopped = now.station == "stopped"
    number = repetition = planned = left = None
    if current is None or current.set_index is None:
        # a rest: between two sets (or before the first)
        if following is not None and following.after_s is not None:
            left = max(0.0, following.after_s - (now.elapsed - now.mark))
        upcoming = following.set_index if following is not None else None
        text = "rest" + ("" if left is None else f" {math.ceil(left - 1e-9):.0f} s")
        if upcoming is not None:
            text += f" · then set {upcoming + 1} of {total}"
        phase = "rest"
    else:
        number = current.set_index + 1
        text = f"Set {number} of {total}"
        if following is not None and following.after_cycles is not None:
            planned = int(round(following.after_cycles))
            repetition = min(planned, int(math.floor(now.cycles + 1e-9)) + 1)
            text += f" · repetition {repetition} of {planned}"
        elif following is not None and following.after_s is not None:
            text += (f" · {duration_text(now.elapsed - now.mark)} of "
                     f"{duration_text(following.after_s)}")
        phase = "set"
        if not now.settled and not stopped:
            phase, text = "settling", text + " · settling onto the path"
    if stopped:
        phase, text = "stopped", text + STOPPED_WORDS
    return SetsProgress(phase=phase, sets=total, set=number, repetition=repetition,
                        repetitions=planned, rest_left_s=left, text=text)


__all__ = ["STOPPED_WORDS", "Published", "sets_progress"]
