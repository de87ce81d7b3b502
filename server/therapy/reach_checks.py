"""An exercise checked against the patient's reach, in cm and plain words.

Before the build: every point of the designed hand path (sampled `SAMPLES` times over one
repetition) must lie in the region (`outside_refusal`: "the circle's top 3 cm is outside this
patient's reach (up to 12 cm above the start point)"). After it: the hand's peak speed at the
chosen period must be at most the top speed, and the period above the joints' T_min under the
derived speed limits (`speed_refusal`: "at 4 s per repetition the hand would move at 31 cm/s;
this patient's top speed is 20 cm/s: choose 6.2 s or longer").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from motions.words import PARTS, SHAPE_WORDS, cm_text
from server.therapy.reach import SIDES, Reach, Side, join_words, limit_text
from server.validation import CommandError

if TYPE_CHECKING:
    from motions.exercises import Exercise

#: Samples of the designed path over one repetition for the checks.
SAMPLES = 2048
#: A path this far past a side (cm) is still inside (rounding of a shape drawn to the edge).
TOLERANCE_CM = 0.05
#: side -> the part of a shape past it ("top" past the up side)
PART_WORDS: dict[Side, str] = {side: PARTS[(axis, int(sign))] for side, (axis, sign) in SIDES.items()}


def designed_path(spec: Exercise) -> np.ndarray:
    """(SAMPLES, 3) m: the designed hand path over one repetition, at phases k period / SAMPLES."""
    from motions.exercises import task_path

    period = float(spec.period)
    return task_path(spec).points(np.arange(SAMPLES) * (period / SAMPLES), period)


def outside_cm(path_m: np.ndarray, reach: Reach) -> dict[Side, float]:
    """How far (cm) the path (M, 3) m goes past each side of the region it crosses, by side."""
    start = reach.start_m()
    out: dict[Side, float] = {}
    for side, (axis, sign) in SIDES.items():
        farthest = 100.0 * float(np.max(sign * (path_m[:, axis] - start[axis])))
        beyond = farthest - reach.extent_cm(side)
        if beyond > TOLERANCE_CM:
            out[side] = beyond
    return out


def outside_refusal(spec: Exercise, reach: Reach) -> CommandError | None:
    """The 422 of a designed path that leaves the region (each side it crosses, the most first,
    with how far and where the region ends), or None when the whole path lies in it."""
    beyond = outside_cm(designed_path(spec), reach)
    if not beyond:
        return None
    sides = sorted(beyond, key=lambda s: -beyond[s])
    shape = SHAPE_WORDS.get(spec.shape, spec.shape)
    parts = [f"the {shape}'s {PART_WORDS[sides[0]]} {cm_text(beyond[sides[0]])} cm"] + [
        f"its {PART_WORDS[s]} {cm_text(beyond[s])} cm" for s in sides[1:]]
    verb = "is" if len(parts) == 1 else "are"
    ends = limit_text(reach, sides)
    what = join_words(parts)
    return CommandError(
        422, f"exercise {spec.name!r}: {what} {verb} outside this patient's reach ({ends}): "
             "make the shape smaller or move its centre",
        {"key": "reach", "reason": "outside_reach", "exercise": spec.name,
         "outside_cm": {s: round(beyond[s], 2) for s in sides}})


def peak_hand_speed_cm_s(spec: Exercise, period: float) -> float:
    """The designed hand path's peak speed (cm/s) at `period` s per repetition."""
    path = designed_path(spec)
    steps = np.linalg.norm(np.diff(np.vstack([path, path[:1]]), axis=0), axis=1)
    return 100.0 * float(steps.max()) * SAMPLES / float(period)


def period_above(seconds: float) -> float:
    """The first period on the 0.1 s grid above `seconds` (s): what a refusal says to choose."""
    return round(math.floor(seconds * 10 + 1e-9) / 10 + 0.1, 1)


def speed_refusal(spec: Exercise, reach: Reach, t_min: float | None) -> CommandError | None:
    """The 422 of a period too short for the patient: the hand faster than the top speed, or
    the period at or below the joints' T_min (`t_min`, s, under the derived speed limits;
    None when the build did not refuse it); None when neither."""
    period = float(spec.period)
    hand = peak_hand_speed_cm_s(spec, period)
    hand_period = hand * period / reach.top_speed_cm_s        # the hand at the top speed, s
    too_fast = hand > reach.top_speed_cm_s + 1e-9
    if not too_fast and (t_min is None or period > t_min):
        return None
    choose = math.ceil(max(hand_period, t_min or 0.0) * 10 - 1e-9) / 10
    if t_min is not None and choose <= t_min:           # the period must be above T_min
        choose = period_above(t_min)
    top = cm_text(reach.top_speed_cm_s)
    if too_fast:
        why = (f"the hand would move at {cm_text(hand)} cm/s; this patient's top speed is "
               f"{top} cm/s")
    else:
        why = (f"the arm's joints would turn faster than this patient's top hand speed "
               f"({top} cm/s) allows them (the hand itself would move at up to {cm_text(hand)} "
               "cm/s)")
    return CommandError(
        422, f"exercise {spec.name!r}: at {period:g} s per repetition {why}: choose "
             f"{choose:.1f} s or longer",
        {"key": "period", "reason": "hand_speed" if too_fast else "speed_limit",
         "exercise": spec.name, "hand_speed_cm_s": round(hand, 2),
         "top_speed_cm_s": reach.top_speed_cm_s, "shortest_period_s": choose})


__all__ = ["PART_WORDS", "SAMPLES", "TOLERANCE_CM", "designed_path", "outside_cm",
           "outside_refusal", "peak_hand_speed_cm_s", "period_above", "speed_refusal"]
