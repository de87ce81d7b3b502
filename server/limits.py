"""A patient's limits, checked in this one place: whoever sets them (a patient saved over REST or
from the console, a session applying its patient's, a restart continuing a session) gives
`check_limits` the three lists and gets the `cpg.JointLimits` the oscillator is bounded by, or a
`CommandError` 422 naming the key and the joint.

A joint's range is lower < upper (rad), inside the robot's range and at least `MIN_RANGE` wide;
its speed limit (rad/s) lies between `MIN_SPEED_LIMIT` and the robot's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from server.validation import MIN_RANGE, MIN_SPEED_LIMIT, CommandError

if TYPE_CHECKING:
    from cpg import JointLimits


class LimitsLike(Protocol):
    """Limits as a client gives them, n numbers each (rad, rad, rad/s): the REST body's `Limits`,
    the console form's `cpg.JointLimits`, a saved patient's record."""

    @property
    def lower(self) -> Sequence[float]: ...

    @property
    def upper(self) -> Sequence[float]: ...

    @property
    def max_velocity(self) -> Sequence[float]: ...


KEYS = ("lower", "upper", "max_velocity")


def _vector(value: object, key: str, n: int, joint_names: Sequence[str]) -> np.ndarray:
    """(n,) finite float64 of `value`, else a 422 naming `limits.<key>`."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = None
    if array is None or array.ndim != 1:
        raise CommandError(422, f"limits.{key} must be a list of {n} numbers (one per joint: "
                                f"{', '.join(joint_names)})", {"key": f"limits.{key}"})
    if array.shape[0] != n:
        raise CommandError(422, f"limits.{key} must list {n} numbers (one per joint: "
                                f"{', '.join(joint_names)}), got {array.shape[0]}",
                           {"key": f"limits.{key}"})
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        j = int(bad[0])
        raise CommandError(422, f"limits.{key} of joint {j + 1} ({joint_names[j]}) is "
                                f"{array[j]!r}; it must be a finite number",
                           {"key": f"limits.{key}", "joint": joint_names[j], "joint_index": j})
    return array


def check_limits(robot: JointLimits, joint_names: Sequence[str], lower: object, upper: object,
                 max_velocity: object) -> JointLimits:
    """(lower, upper, max_velocity), n numbers each (rad, rad, rad/s), as the `cpg.JointLimits`
    they bound, once
    each joint's range lies inside the robot's, is at least MIN_RANGE wide, and its speed limit
    is in [MIN_SPEED_LIMIT, the robot's]; a CommandError 422 otherwise, whose detail names the
    `key` and, per joint, the `joint` and its `joint_index`. `joint_names`: n names for the
    messages."""
    import cpg

    n = robot.n
    names = list(joint_names) + [f"joint {j + 1}" for j in range(len(joint_names), n)]
    lower, upper, vmax = (_vector(value, key, n, names)
                          for key, value in zip(KEYS, (lower, upper, max_velocity)))
    for j in range(n):
        joint = names[j]
        where = {"joint": joint, "joint_index": j}
        lo, hi, v = float(lower[j]), float(upper[j]), float(vmax[j])
        rlo, rhi, rv = float(robot.lower[j]), float(robot.upper[j]), float(robot.max_velocity[j])
        if lo < rlo:
            raise CommandError(422, f"limits.lower of joint {j + 1} ({joint}) is {lo:g} rad, "
                                    f"below the robot's {rlo:g} rad", {"key": "limits.lower", **where})
        if hi > rhi:
            raise CommandError(422, f"limits.upper of joint {j + 1} ({joint}) is {hi:g} rad, "
                                    f"above the robot's {rhi:g} rad", {"key": "limits.upper", **where})
        if not lo < hi:
            raise CommandError(422, f"limits of joint {j + 1} ({joint}): lower {lo:g} rad must "
                                    f"be below upper {hi:g} rad", {"key": "limits.lower", **where})
        if not MIN_SPEED_LIMIT <= v <= rv:
            raise CommandError(422, f"limits.max_velocity of joint {j + 1} ({joint}) must be in "
                                    f"[{MIN_SPEED_LIMIT:g}, {rv:g}] rad/s (the robot's at most), "
                                    f"got {v:g}", {"key": "limits.max_velocity", **where})
        if hi - lo < MIN_RANGE:
            raise CommandError(422, f"limits of joint {j + 1} ({joint}): the range ({lo:g}, "
                                    f"{hi:g}) rad must be at least {MIN_RANGE:g} rad wide",
                               {"key": "limits.upper", **where})
    return cpg.JointLimits(lower, upper, vmax)


def check_limits_of(limits: LimitsLike, robot: JointLimits,
                    joint_names: Sequence[str]) -> JointLimits:
    """`check_limits` of an object with `lower`, `upper` and `max_velocity`."""
    return check_limits(robot, joint_names, limits.lower, limits.upper, limits.max_velocity)


__all__ = ["KEYS", "LimitsLike", "check_limits", "check_limits_of"]
