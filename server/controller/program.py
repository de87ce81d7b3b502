"""The program compiler: a timeline or a program of sets in, the runtime's entries out.

Pure functions, no I/O: they check what a client asked for against the motions and the bounds in
force (through a `Validator`) and give back the `Compiled` program, both as the runtime plays it
(`server.runtime.commands.ProgramEntry`, motions by id) and as clients read it
(`server.records.ProgramEntryResolved`, motions by name). Every entry is checked before anything
runs; a refusal is a `CommandError` naming the entry (`entries[i]` or `sets[k]`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from server.records import ExerciseSet, JSONObject, ProgramEntryResolved
from server.runtime.commands import ProgramEntry
from server.runtime.shared import HOLD_ID
from server.validation import (MAX_PROGRAM_SECONDS, CommandError, ResolvedEntry, Validator,
                               check_owner)

__all__ = ["MAX_REST_S", "MAX_SETS", "REST_MOTION", "Compiled", "compile_entries", "sets",
           "timeline"]

#: most sets in one program of sets; longest rest between two sets, s
MAX_SETS = 100
MAX_REST_S = 3600.0
#: the name a program's rest (the arm holds the posture reached) has in the program's entries
REST_MOTION = "rest"


@dataclass(frozen=True)
class Compiled:
    """A checked program: `commands` for the runtime (motion ids, HOLD_ID for a rest) and
    `records` for clients (motion names, "rest" for a rest), entry for entry."""

    commands: tuple[ProgramEntry, ...]
    records: tuple[ProgramEntryResolved, ...]


#: no program sent yet (or the last one was lost with a runtime that died)
NO_PROGRAM = Compiled((), ())


def compile_entries(entries: Iterable[ResolvedEntry]) -> Compiled:
    """Both forms of checked entries (see `Compiled`)."""
    resolved = tuple(entries)
    commands = tuple(ProgramEntry(t=e.t, motion=HOLD_ID if e.motion is None else e.motion.id,
                                  period=e.period, after_cycles=e.after_cycles, after_s=e.after_s,
                                  set_index=e.set_index)
                     for e in resolved)
    records = tuple(ProgramEntryResolved(t=e.t, motion=REST_MOTION if e.motion is None
                                         else e.motion.name, period=e.period,
                                         after_cycles=e.after_cycles, after_s=e.after_s,
                                         set_index=e.set_index)
                    for e in resolved)
    return Compiled(commands, records)


def timeline(validator: Validator, entries: Sequence[JSONObject], current_motion: str,
             patient: int | None) -> Compiled:
    """A timeline [{"t": s from the start, "motion": name?, "period": s?}] (t non-decreasing)
    that starts from `current_motion`; a patient's exercise only while `patient` is theirs."""
    resolved = validator.program(entries, current_motion)
    for entry in resolved:
        if entry.motion is not None:
            check_owner(entry.motion, patient)
    return compile_entries(resolved)


def sets(validator: Validator, exercise_sets: Sequence[ExerciseSet], rest_s: float,
         patient: int | None) -> Compiled:
    """A program of sets: each set plays its exercise at its period for its repetitions (cycles
    of the phase) or minutes, with a rest of `rest_s` s between sets, and a rest after the last
    (the arm holds the posture it reached). Entry times are where each entry starts when every
    set before it runs to plan; the runtime starts each entry when the one before is done."""
    if not exercise_sets:
        raise CommandError(422, "sets: a program needs at least one set", {"key": "sets"})
    if len(exercise_sets) > MAX_SETS:
        raise CommandError(422, f"sets: at most {MAX_SETS} sets, got {len(exercise_sets)}",
                           {"key": "sets"})
    if not (math.isfinite(rest_s) and 0.0 <= rest_s <= MAX_REST_S):
        raise CommandError(422, f"rest_s must be in [0, {MAX_REST_S:g}] s, got "
                                f"{rest_s!r}", {"key": "rest_s"})
    entries: list[ResolvedEntry] = []
    planned = 0.0            # program time each entry starts at, if all runs to plan
    trigger: dict[str, float] = {}
    for k, one in enumerate(exercise_sets):
        where = f"sets[{k}]"
        try:
            info = validator.lookup(one.exercise)
            check_owner(info, patient)
            if info.kind != "periodic":
                raise CommandError(422, f"{info.name!r} is a posture; a set needs "
                                        "an exercise that repeats", {"key": "exercise"})
            period = validator.resolve_period(info, one.period)
        except CommandError as exc:
            exc.detail.setdefault("index", k)
            exc.message = f"{where}: {exc.message}"
            exc.args = (exc.message,)
            raise
        if k and rest_s > 0:
            entries.append(ResolvedEntry(t=planned, motion=None, period=None, **trigger))
            trigger = {"after_s": rest_s}
            planned += rest_s
        entries.append(ResolvedEntry(t=planned, motion=info, period=period, set_index=k,
                                     **trigger))
        if one.repetitions is not None:
            trigger = {"after_cycles": float(one.repetitions)}
            planned += one.repetitions * period
        else:
            trigger = {"after_s": 60.0 * float(one.minutes)}
            planned += 60.0 * float(one.minutes)
    if planned > MAX_PROGRAM_SECONDS:
        raise CommandError(422, f"the sets last {planned / 3600:.1f} h; at most "
                                f"{MAX_PROGRAM_SECONDS / 3600:g} h", {"key": "sets"})
    entries.append(ResolvedEntry(t=planned, motion=None, period=None, **trigger))
    return compile_entries(entries)
