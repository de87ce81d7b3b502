"""What an exercise that cannot be done says: `ExerciseRefused` (plain words and the fields a 422
body carries), and the refusal naming the first point and joint outside the limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np

from cpg import JointLimits
from motions.exercises.spec import Exercise
from motions.words import shape_point_text

if TYPE_CHECKING:
    from motions.robots import Robot

RefusalReason = Literal["unreachable", "not_closed", "position_limit", "speed_limit", "no_fit", "robot"]


class ExerciseRefused(ValueError):
    """An exercise the robot or the limits cannot do. The message says why in plain words.

    Attributes:
        reason: "unreachable" (a point cannot be reached with the tool orientation held),
            "not_closed" (the joint path does not close), "position_limit" (a joint leaves its
            lower/upper limit), "speed_limit" (the period is at or below T_min), "no_fit" (no
            Fourier fit within the tolerance), "robot" (the spec names another robot).
        exercise: the exercise name.
        point: index of the path sample (0..samples-1) where it fails, or None.
        position: that point's [x, y, z] (m), or None.
        joint: joint name, or None. joint_index: 0-based joint index, or None.
        limit: "lower", "upper" or "max_velocity" (which limit), or None.
        bound: that limit's value (rad, or rad/s for max_velocity), or None.
        value: the joint's value there (rad, or rad/s), or None.
        t_min: the shortest feasible period (s) for a speed_limit refusal, else None.
    """

    def __init__(self, message: str, *, reason: RefusalReason, exercise: str, point: int | None = None,
                 position: Sequence[float] | np.ndarray | None = None, joint: str | None = None,
                 joint_index: int | None = None,
                 limit: str | None = None, bound: float | None = None, value: float | None = None,
                 t_min: float | None = None) -> None:
        super().__init__(message)
        self.message, self.reason, self.exercise = message, reason, exercise
        self.point = point
        self.position = None if position is None else [float(v) for v in position]
        self.joint, self.joint_index, self.limit = joint, joint_index, limit
        self.bound = None if bound is None else float(bound)
        self.value = None if value is None else float(value)
        self.t_min = None if t_min is None else float(t_min)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready fields (for a 422 body): message, reason, exercise, point, position, joint, ..."""
        return {k: getattr(self, k) for k in (
            "message", "reason", "exercise", "point", "position", "joint", "joint_index", "limit", "bound",
            "value", "t_min")}

    def __reduce__(self):  # keyword-only fields: pickle them explicitly (the worker sends refusals back)
        fields = self.to_dict()
        message = fields.pop("message")
        return (_rebuild_refusal, (message, fields))


def _rebuild_refusal(message: str, fields: dict[str, object]) -> ExerciseRefused:
    return ExerciseRefused(message, **fields)


def _whose(robot: Robot, limit: str, j: int, bound: float) -> str:
    """"its" for the robot's own limit, "its allowed" for a narrower one (a patient's)."""
    own = robot.limits.lower[j] if limit == "lower" else robot.limits.upper[j]
    return "its" if bound == own else "its allowed"


def _position_refusal(spec: Exercise, robot: Robot, qs: np.ndarray, points: np.ndarray, limits: JointLimits,
                      first: int = 0) -> ExerciseRefused | None:
    """The first (point, joint) of qs (M, n) rad outside `limits` (strict), as an ExerciseRefused, or None.

    Row r of qs is the posture at points[first + r] (points: the whole path, (N, 3) m).
    """
    lower, upper = limits.lower, limits.upper
    bad = np.argwhere((qs <= lower) | (qs >= upper))
    if bad.size == 0:
        return None
    r, j = (int(v) for v in bad[0])
    k = first + r
    below = qs[r, j] <= lower[j]
    limit, bound = ("lower", lower[j]) if below else ("upper", upper[j])
    xyz = points[k]
    return ExerciseRefused(
        f"exercise {spec.name!r}: {shape_point_text(spec.shape, xyz, spec.centre)}, needs joint {j + 1} ({robot.joint_names[j]}) at {math.degrees(qs[r, j]):.1f} deg, "
        f"{'below' if below else 'above'} {_whose(robot, limit, j, bound)} {limit} limit {math.degrees(bound):.1f} deg",
        reason="position_limit", exercise=spec.name, point=k, position=xyz, joint=robot.joint_names[j],
        joint_index=j, limit=limit, bound=bound, value=qs[r, j],
    )
