"""A patient's limits: checked against the robot's, and made the `cpg.JointLimits` they bound.

A patient's range of motion is per joint: lower < upper (rad), inside the robot's range and at
least `server.validation.MIN_RANGE` wide, and a speed limit (rad/s) between
`server.validation.MIN_SPEED_LIMIT` and the robot's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from server.validation import MIN_RANGE, MIN_SPEED_LIMIT, CommandError

if TYPE_CHECKING:
    from cpg import JointLimits


class LimitsLike(Protocol):
    """Limits as a client gives them: n numbers each (the REST body's `Limits`, the console's
    form), rad and rad/s."""

    @property
    def lower(self) -> Sequence[float]: ...

    @property
    def upper(self) -> Sequence[float]: ...

    @property
    def max_velocity(self) -> Sequence[float]: ...


def check_limits(limits: LimitsLike, robot_limits: JointLimits,
                 joint_names: list[str]) -> dict[str, list[float]]:
    """A patient's {"lower", "upper", "max_velocity"} (n numbers each, rad and rad/s) checked
    against the robot's: inside the robot's range and at least MIN_RANGE rad wide,
    MIN_SPEED_LIMIT <= max_velocity <= the robot's (finite: pydantic refuses inf and NaN). Raises CommandError 422 naming the field (`key`) and the joint."""
    n = robot_limits.n
    out: dict[str, list[float]] = {}
    for key in ("lower", "upper", "max_velocity"):
        values = getattr(limits, key)
        if len(values) != n:
            raise CommandError(422, f"limits.{key} must list {n} numbers (one per joint: "
                                    f"{', '.join(joint_names)}), got {len(values)}",
                               {"key": f"limits.{key}"})
        out[key] = [float(v) for v in values]
    for j in range(n):
        joint = joint_names[j]
        lo, hi, v = out["lower"][j], out["upper"][j], out["max_velocity"][j]
        rlo, rhi, rv = (float(robot_limits.lower[j]), float(robot_limits.upper[j]),
                        float(robot_limits.max_velocity[j]))
        if lo < rlo:
            raise CommandError(422, f"limits.lower of joint {j + 1} ({joint}) is {lo:g} rad, "
                                    f"below the robot's {rlo:g} rad",
                               {"key": "limits.lower", "joint": joint, "joint_index": j})
        if hi > rhi:
            raise CommandError(422, f"limits.upper of joint {j + 1} ({joint}) is {hi:g} rad, "
                                    f"above the robot's {rhi:g} rad",
                               {"key": "limits.upper", "joint": joint, "joint_index": j})
        if not lo < hi:
            raise CommandError(422, f"limits of joint {j + 1} ({joint}): lower {lo:g} rad must "
                                    f"be below upper {hi:g} rad",
                               {"key": "limits.lower", "joint": joint, "joint_index": j})
        if not MIN_SPEED_LIMIT <= v <= rv:
            raise CommandError(422, f"limits.max_velocity of joint {j + 1} ({joint}) must be in "
                                    f"[{MIN_SPEED_LIMIT:g}, {rv:g}] rad/s (the robot's at most), "
                                    f"got {v:g}",
                               {"key": "limits.max_velocity", "joint": joint, "joint_index": j})
        if hi - lo < MIN_RANGE:
            raise CommandError(422, f"limits of joint {j + 1} ({joint}): the range ({lo:g}, "
                                    f"{hi:g}) rad must be at least {MIN_RANGE:g} rad wide",
                               {"key": "limits.upper", "joint": joint, "joint_index": j})
    return out


def joint_limits(limits: dict[str, list[float]]) -> JointLimits:
    """The `cpg.JointLimits` of checked limits ({"lower", "upper", "max_velocity"}, (n,) each)."""
    import cpg

    return cpg.JointLimits(np.asarray(limits["lower"], dtype=np.float64),
                           np.asarray(limits["upper"], dtype=np.float64),
                           np.asarray(limits["max_velocity"], dtype=np.float64))


__all__ = ["LimitsLike", "check_limits", "joint_limits"]
