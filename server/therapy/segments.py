"""The exercises of a session's recording, as the therapist planned and counts them.

- **A set** of a program of sets is every sample the runtime recorded for it (the recording's
  `program` and `set` columns): one exercise however often it was stopped and resumed, or the
  runtime restarted, inside it. Its repetitions are the runtime's own count (the `reps` column:
  whole cycles of the exercise's phase once the hand is on its path), so the report says what
  the program played. It is named as planned: "Set 2 of 3: vertical circle 10 cm, 5 repetitions
  at 6 s" (the plan is the program's row in the history; without it, "Set 2: ...").
- **Outside a program**, each run of one periodic motion played by hand is one exercise, however
  often its period was changed or it was stopped ("at 5-7 s" when the period changed).

Rests, holds and postures are left out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from server.records import ExerciseSet
from server.storage.therapy import PatientStore

if TYPE_CHECKING:
    from motions.library import Library
    from server.therapy.report import ExerciseSegment, Recording

#: a program's sets as planned, by the program's id (its row in the history)
Plans = Mapping[int, Sequence[ExerciseSet]]


@dataclass(frozen=True)
class _Run:
    """Samples k..j (inclusive) of one exercise; `program`, `set` from 1 (0: played by hand)."""

    k: int
    j: int
    program: int
    set: int


def exercise_segments(rec: Recording, patients: PatientStore, library: Library,
                      plans: Plans | None = None) -> list[ExerciseSegment]:
    """The exercises of a recording (see the module doc), in order. `plans`: the sets of each
    program played, by program id (`plans_from_history`)."""
    from server.therapy.report import ExerciseSegment

    plans = plans or {}
    segments = []
    for run in _runs(rec):
        k, j = run.k, run.j
        moving = rec.moving[k:j + 1]
        if j <= k or not moving.any():
            continue
        motion = str(rec.motion[k:j + 1][moving][0])
        periods = rec.period[k:j + 1][moving]
        periods = periods[np.isfinite(periods)]
        if periods.size == 0:
            continue
        period = float(np.median(periods))
        what, description, path = describe_motion(motion, period, patients, library)
        stops = int(np.sum(np.diff(moving.astype(np.int8)) > 0))   # restarts of the motion
        reps = None
        if run.set:
            reps = set_repetitions(rec.reps[k:j + 1], period, rec.rate if len(rec) > 1 else 100.0)
            name = set_name(run.set, plans.get(run.program), what, period)
        else:
            name = f"{what}, {period_words(periods)}"
        # from the sample before the first: the phase travelled while joining counts for nothing
        t0, t1 = float(rec.t[max(k - 1, 0)]), float(rec.t[j])
        if t1 > t0:
            segments.append(ExerciseSegment(name=name, t_start=t0, t_end=t1, desired_path=path,
                                            motion=motion, description=description,
                                            repetitions=reps, interruptions=stops))
    return segments


def _runs(rec: Recording) -> list[_Run]:
    """The recording cut into sets (a change of program or set) and, outside them, into runs of
    one motion played by hand (holds and rests between two parts of one motion stay in it)."""
    N = len(rec)
    program = rec.program.astype(np.int64)
    sets = rec.set.astype(np.int64)
    sets[program == 0] = 0
    moving = rec.moving
    runs: list[_Run] = []
    k = 0
    while k < N:
        j = k
        if sets[k]:
            while j + 1 < N and sets[j + 1] == sets[k] and program[j + 1] == program[k]:
                j += 1
            runs.append(_Run(k, j, int(program[k]), int(sets[k])))
        else:
            # by hand: one motion, through its stops, up to another motion or a set
            motion = rec.motion[k] if moving[k] else None
            while j + 1 < N and not sets[j + 1]:
                nxt = rec.motion[j + 1]
                if moving[j + 1]:
                    if motion is not None and nxt != motion:
                        break
                    motion = nxt
                j += 1
            if motion is not None:
                last = k + int(np.flatnonzero(moving[k:j + 1])[-1])    # to its last sample
                runs.append(_Run(k, last, 0, 0))
        k = j + 1
    return runs


def set_repetitions(reps: np.ndarray, period: float, rate: float) -> int:
    """A set's repetitions from the runtime's count: the last recorded value, which is at most one
    recording interval (a late tick: 1.5) short of the count at the set's end."""
    finite = reps[np.isfinite(reps)]
    if finite.size == 0:
        return 0
    slack = 1.5 / (rate * period) if rate > 0 and period > 0 else 0.0
    return int(math.floor(float(finite[-1]) + slack + 1e-9))


def set_name(number: int, plan: Sequence[ExerciseSet] | None, what: str, period: float) -> str:
    """"Set 2 of 3: <what>, 5 repetitions at 6 s" (from the plan; "Set 2: <what> at 6 s"
    without it)."""
    if plan is None or not 1 <= number <= len(plan):
        return f"Set {number}: {what} at {period:g} s"
    planned = plan[number - 1]
    amount = (f"{planned.repetitions} repetition{'s' if planned.repetitions != 1 else ''}"
              if planned.repetitions is not None else f"{planned.minutes:g} min")
    return f"Set {number} of {len(plan)}: {what}, {amount} at {period:g} s"


def period_words(periods: np.ndarray) -> str:
    """"at 6 s", or "at 5-7 s" when the period changed."""
    lo, hi = float(np.min(periods)), float(np.max(periods))
    if hi - lo < 0.05:
        return f"at {np.median(periods):.3g} s"
    return f"at {lo:.3g}-{hi:.3g} s"


def plans_from_history(items: Sequence[Mapping[str, object]]) -> dict[int, list[ExerciseSet]]:
    """The sets of every accepted program of sets among history items (`History.page`), by id."""
    plans: dict[int, list[ExerciseSet]] = {}
    for item in items:
        request = item.get("request")
        if item.get("kind") != "program" or not item.get("accepted") \
                or not isinstance(request, dict) or "sets" not in request:
            continue
        try:
            plans[int(str(item["id"]))] = [ExerciseSet.model_validate(s) for s in request["sets"]]
        except (ValueError, TypeError):
            continue            # a row this version cannot read: named without its plan
    return plans


def describe_motion(name: str, period: float, patients: PatientStore,
                    library: Library) -> tuple[str, str, np.ndarray | None]:
    """(what the therapist calls it, its shape in words, designed end-effector path (M, 3) m at
    `period` s or None): a patient's saved exercise (their name for it) first, then the motion
    library (its name in words)."""
    from motions.exercises.spec import PERIOD_WORDS

    saved = patients.exercise_named(name)
    words = name.replace("_", " ")          # as the console lists it
    if saved is not None and saved.path:
        shape = saved.description.split(PERIOD_WORDS)[0]
        return words, shape, np.asarray(saved.path, dtype=np.float64)
    if name in library:
        entry = library.get(name)
        try:
            return words, entry.description, entry.task_path(period)
        except Exception:  # noqa: BLE001 - the reference is the target then
            return words, entry.description, None
    return words, "", None


__all__ = ["Plans", "describe_motion", "exercise_segments", "period_words", "plans_from_history",
           "set_name", "set_repetitions"]
