"""Validation of what clients ask for, done once, in the API process, before anything is sent to
the runtime: motion names, periods against T_min (through `cpg.prepare`, the CPG's own check),
finite numbers within the configured bounds, program timelines.

Every refusal is a `CommandError` whose message names the key and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from server.records import JSONValue

if TYPE_CHECKING:
    from cpg import JointLimits, Motion

#: Largest number of entries in one program, and the latest entry time (s).
MAX_PROGRAM_ENTRIES = 1000
MAX_PROGRAM_SECONDS = 24 * 3600.0
#: the slowest speed limit and the narrowest range a joint may be given (rad/s, rad): below
#: them settling into new bounds takes unboundedly long, and 5e-324 underflows (0.01 rad/s is
#: 0.57 deg/s; 0.02 rad is 1.1 deg). tests/test_station.py times the settling at these values.
MIN_SPEED_LIMIT = 0.01
MIN_RANGE = 0.02


class CommandError(Exception):
    """A refused request. `status_code` is the HTTP status the REST layer answers with
    (401 unauthorised, 409 conflict with the current state, 422 invalid value, 503 the runtime
    or the history is not available); `message` is one line naming the key and what is allowed;
    `detail` carries machine-readable facts (e.g. {"valid": [...]} or {"t_min": 4.1})."""

    def __init__(self, status_code: int, message: str,
                 detail: dict[str, JSONValue] | None = None) -> None:
        super().__init__(message)
        self.status_code = int(status_code)
        self.message = message
        self.detail = dict(detail or {})


@dataclass(frozen=True)
class LibraryMotion:
    """A library entry as the server sees it; `t_min` is computed here from the robot's limits.

    id: index in the library's name list (what crosses to the runtime). kind: "periodic" |
    "posture". nominal_period, t_min: s (t_min is 0 for a posture).
    """

    id: int
    name: str
    kind: str
    nominal_period: float | None
    t_min: float
    description: str
    motion: Motion            # cpg.FourierMotion | cpg.ConstantMotion
    #: the patient an exercise was designed for (None: a library motion, anyone's)
    owner: int | None = None


@dataclass(frozen=True)
class ResolvedEntry:
    """A validated program entry (of a timeline or a program of sets): `motion` at `period` (s or
    None), or a rest (`motion` None: the arm holds the posture it reached), due at `t` s of
    program time, or `after_cycles` cycles / `after_s` s after the entry before it (the runtime's
    rules: `server.runtime.commands.ProgramEntry`); `set_index`: the set (from 0) it plays, for
    a program of sets."""

    t: float
    motion: LibraryMotion | None
    period: float | None
    after_cycles: float | None = None
    after_s: float | None = None
    set_index: int | None = None


def check_owner(info: LibraryMotion, patient: int | None) -> None:
    """A patient's exercise plays only while that patient (`patient`: the one on the station, or
    None) is on the station (their session runs), so their limits and T_min bind it; 409
    otherwise."""
    if info.owner is not None and info.owner != patient:
        raise CommandError(409, f"exercise {info.name!r} was designed for patient "
                                f"{info.owner}; it plays only in their session, inside their "
                                "limits: start a session for them first",
                           {"key": "motion", "owner": info.owner})


def finite_number(name: str, value: object, *, low: float | None = None, high: float | None = None,
                  strict_low: bool = False) -> float:
    """`value` as a float, or a 422 naming `name` and the allowed range."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CommandError(422, f"{name} must be a number, got {value!r}", {"key": name})
    number = float(value)
    if not math.isfinite(number):
        raise CommandError(422, f"{name} must be a finite number, got {value!r}", {"key": name})
    if low is not None and (number <= low if strict_low else number < low):
        op = ">" if strict_low else ">="
        raise CommandError(422, f"{name} must be {op} {low:g}, got {number:g}", {"key": name})
    if high is not None and number > high:
        raise CommandError(422, f"{name} must be <= {high:g}, got {number:g}", {"key": name})
    return number


class Validator:
    """Checks requests against the robot's limits and the library (built once per service).

    Args:
        motions: name -> LibraryMotion, in id order.
        limits: the robot's `cpg.JointLimits`.
        max_period, max_gamma: the largest period (s) and gamma a client may set.
    """

    def __init__(self, motions: dict[str, LibraryMotion], limits: JointLimits, *, max_period: float,
                 max_gamma: float) -> None:
        import cpg

        self._cpg = cpg
        self.motions = motions
        self.limits = limits
        self.max_period = float(max_period)
        self.max_gamma = float(max_gamma)

    def lookup(self, name: object) -> LibraryMotion:
        if not isinstance(name, str) or name not in self.motions:
            valid = list(self.motions)
            raise CommandError(422, f"unknown motion {name!r}; valid motions: {', '.join(valid)}",
                               {"key": "motion", "valid": valid})
        return self.motions[name]

    def gamma(self, gamma: object) -> float:
        return finite_number("gamma", gamma, low=0.0, high=self.max_gamma)

    def period(self, period: object) -> float:
        return finite_number("period", period, low=0.0, strict_low=True, high=self.max_period)

    def resolve_period(self, info: LibraryMotion, period: float | None) -> float | None:
        """The period `info` will play at, checked with the CPG's own validation (`prepare`,
        which also caches what the switch needs)."""
        cpg = self._cpg
        if info.kind != "periodic":
            if period is not None:
                raise CommandError(422, f"motion {info.name!r} is a posture; it takes no period",
                                   {"key": "period", "motion": info.name})
            try:                      # inside the bounds in force (a patient's may be narrower)
                cpg.prepare(info.motion, self.limits, None)
            except cpg.InfeasibleMotionError as exc:
                raise CommandError(
                    422, f"posture {info.name!r} is outside the limits in force: {exc}",
                    {"key": "motion", "joint": exc.joint, "value": exc.value,
                     "bound": exc.bound}) from None
            return None
        target = float(period if period is not None else info.nominal_period)
        if not math.isfinite(target) or target <= 0 or target > self.max_period:
            raise CommandError(422, f"period must be in (0, {self.max_period:g}] s, "
                                    f"got {target:g}", {"key": "period"})
        if target <= info.t_min:
            raise CommandError(
                422, f"period {target:g} s is too short for motion {info.name!r}: the shortest "
                     f"allowed (T_min) is {info.t_min:.4g} s; choose a longer period",
                {"key": "period", "t_min": info.t_min, "motion": info.name})
        try:
            with np.errstate(all="ignore"):
                cpg.prepare(info.motion, self.limits, target)
        except cpg.PeriodTooShortError as exc:
            raise CommandError(
                422, f"period {target:g} s is too short for motion {info.name!r}: the shortest "
                     f"allowed (T_min) is {exc.t_min:.4g} s (the velocity limit of joint "
                     f"{exc.joint + 1}); choose a longer period",
                {"key": "period", "t_min": exc.t_min, "motion": info.name}) from None
        except cpg.InfeasibleMotionError as exc:
            raise CommandError(
                422, f"motion {info.name!r} at period {target:g} s is infeasible: {exc}",
                {"key": "motion", "joint": exc.joint, "time": exc.time, "value": exc.value,
                 "bound": exc.bound}) from None
        except cpg.CPGError as exc:
            raise CommandError(422, f"motion {info.name!r}: {exc}", {"key": "motion"}) from None
        return target

    def program(self, entries: object, current_motion: str) -> list[ResolvedEntry]:
        """Validate a timeline [{"t", "motion"?, "period"?}] starting from `current_motion`."""
        if not isinstance(entries, list) or not entries:
            raise CommandError(422, "a program needs a non-empty list of entries", {"key": "entries"})
        if len(entries) > MAX_PROGRAM_ENTRIES:
            raise CommandError(422, f"a program has at most {MAX_PROGRAM_ENTRIES} entries, "
                                    f"got {len(entries)}", {"key": "entries"})
        motion_name, last_t = current_motion, 0.0
        resolved = []
        for i, entry in enumerate(entries):
            where = f"entries[{i}]"
            if not isinstance(entry, dict):
                raise CommandError(422, f"{where} must be an object with t, motion, period", {"index": i})
            unknown = set(entry) - {"t", "motion", "period"}
            if unknown:
                raise CommandError(422, f"{where} has unknown key(s) {sorted(unknown)}; allowed: "
                                        "t, motion, period", {"index": i})
            try:
                t = finite_number(f"{where}.t", entry.get("t"), low=0.0, high=MAX_PROGRAM_SECONDS)
                if t < last_t:
                    raise CommandError(422, f"{where}.t = {t:g} s is before the previous entry's "
                                            f"{last_t:g} s; times must not decrease", {"index": i})
                motion, period = entry.get("motion"), entry.get("period")
                if motion is None and period is None:
                    raise CommandError(422, f"{where} needs motion, period or both", {"index": i})
                if period is not None:
                    period = finite_number(f"{where}.period", period, low=0.0, strict_low=True,
                                           high=self.max_period)
                if motion is not None and not isinstance(motion, str):
                    raise CommandError(422, f"{where}.motion must be a string", {"index": i})
                info = self.lookup(motion if motion is not None else motion_name)
                if motion is None and info.kind != "periodic":
                    raise CommandError(422, f"{where}: motion {info.name!r} is a posture; a "
                                            "period needs a periodic motion", {"index": i})
                target = self.resolve_period(info, period)
            except CommandError as exc:
                exc.detail.setdefault("index", i)
                if not exc.message.startswith(where):
                    exc.message = f"{where}: {exc.message}"
                    exc.args = (exc.message,)
                raise
            resolved.append(ResolvedEntry(t=t, motion=info, period=target))
            motion_name, last_t = info.name, t
        return resolved
