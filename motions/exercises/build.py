"""`build_exercise`: a spec -> IK loop -> Fourier fit -> checked `ExerciseBuild`, in this process."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cpg import FourierMotion, InfeasibleMotionError, JointLimits, PeriodTooShortError
from motions.exercises.refusal import ExerciseRefused, _position_refusal, _whose
from motions.exercises.spec import Exercise, FigureEightPath, describe, parse_exercise, task_path
from motions.words import shape_point_text

if TYPE_CHECKING:
    from motions.robots import Robot


@dataclass(frozen=True)
class ExerciseBuild:
    """A built exercise.

    Attributes:
        spec: the spec it was built from.
        motion: the cpg.FourierMotion (n joints, rad; nominal period = spec.period s).
        t_min: shortest feasible period (s) under the limits it was built against.
        t_min_robot: the same under the robot's own limits (<= t_min).
        fit_error_mm: max end-effector distance (mm) of the fitted motion to the designed path,
            checked on a grid 4 times finer than the samples.
        orientation_error_deg: max tool orientation error (deg) on the same grid.
        harmonics: number of Fourier harmonics.
        path: (samples, 3) m, the designed end-effector path at tau_k = k period / samples (a
            closed loop: the first point follows the last), for a 3-D preview.
        joint_path: (samples, n) rad, the IK joint loop at the same phases.
        joint_names: the n joint names.
        max_speed_deg_s: (n,) peak joint speeds at the nominal period (deg/s).
        robot: the robot's name. tool_rpy_deg: the tool orientation held (roll, pitch, yaw, deg).
    """

    spec: Exercise
    motion: FourierMotion
    t_min: float
    t_min_robot: float
    fit_error_mm: float
    orientation_error_deg: float
    harmonics: int
    path: np.ndarray
    joint_path: np.ndarray
    joint_names: tuple[str, ...]
    max_speed_deg_s: np.ndarray
    robot: str
    tool_rpy_deg: tuple[float, float, float]

    @property
    def name(self) -> str:
        return self.spec.name

    def library_record(self, *, order: int = 1000) -> dict[str, object]:
        """The exercise as a motion-library record (the `motions.build` format), JSON-ready.

        `motions.library.entry_from_record(record)` turns it into a MotionEntry like the library's
        (t_min there is the robot's, as for every library motion). Its `task` is the circle or the
        line itself; a figure-eight's is a closed waypoint path through the designed samples (the
        same curve; its timing along the curve is the spline's, not the motion's).
        """
        from motions.paths import WaypointPath

        path = task_path(self.spec)
        if isinstance(path, FigureEightPath):
            path = WaypointPath(waypoints=tuple(tuple(float(v) for v in p) for p in self.path))
        return {
            "format": 1, "name": self.spec.name, "robot": self.robot, "description": describe(self.spec),
            "kind": "periodic", "order": int(order), "joint_names": list(self.joint_names),
            "nominal_period": float(self.spec.period), "harmonics": self.harmonics,
            "offset": self.motion.offset.tolist(), "cos": self.motion.cos.tolist(), "sin": self.motion.sin.tolist(),
            "fit_error_mm": float(self.fit_error_mm), "orientation_error_deg": float(self.orientation_error_deg),
            "t_min": float(self.t_min_robot), "max_speed_deg_s": [float(v) for v in self.max_speed_deg_s],
            "tool_rpy_deg": [float(v) for v in self.tool_rpy_deg],
            "task": path.model_dump(mode="json", exclude_none=True), "samples": int(self.spec.samples),
            "tolerance_mm": float(self.spec.tolerance_mm),
        }


_ROBOTS: dict[str, Robot] = {}
_ROBOTS_LOCK = threading.Lock()


def _robot(name: str) -> Robot:
    from motions.robots import load_robot

    with _ROBOTS_LOCK:
        if name not in _ROBOTS:
            _ROBOTS[name] = load_robot(name)
        return _ROBOTS[name]


def _effective_limits(robot: Robot, limits: JointLimits | None) -> JointLimits:
    """The given limits intersected with the robot's (a limit is never wider than the robot's)."""
    if limits is None:
        return robot.limits
    if limits.n != robot.n:
        raise ValueError(f"limits have {limits.n} joints but robot {robot.name!r} has {robot.n}")
    return JointLimits(np.maximum(limits.lower, robot.limits.lower), np.minimum(limits.upper, robot.limits.upper),
                       np.minimum(limits.max_velocity, robot.limits.max_velocity))


def build_exercise(spec: Exercise | dict, limits: JointLimits | None = None,
                   robot: Robot | None = None) -> ExerciseBuild:
    """Build `spec` into a periodic joint motion checked against `limits` (in this process).

    Args:
        spec: a CircleExercise, LineExercise or FigureEightExercise (or a dict: `parse_exercise`).
        limits: cpg.JointLimits (rad, rad/s): the robot's (None) or a patient's narrower ones; they
            are intersected with the robot's.
        robot: a motions.robots.Robot (default: spec.robot, loaded once per process).

    Raises:
        ExerciseRefused: a point out of reach, a joint outside its limit (the part of the shape and
            where it is, in cm, the joint and the limit named; the sample index in `point`), the period at or below T_min (joint and T_min named), or no fit.
        pydantic.ValidationError: a dict that is not a valid spec.
    """
    from motions.fitting import fit_loop
    from motions.ik import IKError, solve_loop, solve_pose

    if isinstance(spec, dict):
        spec = parse_exercise(spec)
    robot = _robot(spec.robot) if robot is None else robot
    if robot.name != spec.robot:
        raise ExerciseRefused(f"exercise {spec.name!r} is for robot {spec.robot!r}, not {robot.name!r}",
                              reason="robot", exercise=spec.name)
    limits = _effective_limits(robot, limits)
    path = task_path(spec)
    period = float(spec.period)
    tau = np.arange(spec.samples) * (period / spec.samples)
    points = path.points(tau, period)
    rotation = robot.tool_rotation

    try:
        qs = solve_loop(robot, points, rotation, times=tau)
    except IKError as exc:
        k = exc.point
        xyz = points[k] if k is not None else None
        where = shape_point_text(spec.shape, xyz, spec.centre) if xyz is not None else "the path"
        if exc.joint is not None:
            # the robot's own limit: the IK posture is a function of the target, so re-solving this
            # point from rest gives the joint's value there
            try:
                q = solve_pose(robot, points[k], rotation).q
            except IKError:
                q = None
            refusal = None if q is None else _position_refusal(spec, robot, q[None, :], points, robot.limits, first=k)
            if refusal is not None:
                raise refusal from None
            j = robot.joint_names.index(exc.joint)
            raise ExerciseRefused(f"exercise {spec.name!r}: {where}, needs joint {j + 1} ({exc.joint}) outside "
                                  "its limit", reason="position_limit", exercise=spec.name, point=k, position=xyz,
                                  joint=exc.joint, joint_index=j) from None
        if exc.residual > 0:
            raise ExerciseRefused(
                f"exercise {spec.name!r}: {where}, is out of the arm's reach with the hand held as the exercises "
                f"hold it (it stays {exc.residual * 100:.1f} cm away): make the shape smaller or move its centre "
                "closer", reason="unreachable", exercise=spec.name, point=k, position=xyz) from None
        raise ExerciseRefused(f"exercise {spec.name!r}: the arm's joints do not come back to where they started "
                              f"after one repetition (near {where}): change the size or the centre a little",
                              reason="not_closed", exercise=spec.name, point=k, position=xyz) from None

    refusal = _position_refusal(spec, robot, qs, points, limits)
    if refusal is not None:
        raise refusal

    try:
        fit = fit_loop(robot, qs, period, lambda t: path.points(t, period), rotation=rotation,
                       tolerance=spec.tolerance_mm * 1e-3, max_harmonics=spec.max_harmonics, name=spec.name)
    except ValueError as exc:
        raise ExerciseRefused(str(exc), reason="no_fit", exercise=spec.name) from None
    motion = fit.motion
    try:
        motion.check(limits, period=period)
    except InfeasibleMotionError as exc:
        k = int(round(exc.time / period * spec.samples)) % spec.samples
        j = exc.joint
        limit = "upper" if exc.value >= exc.bound else "lower"
        xyz = points[k]
        where = shape_point_text(spec.shape, xyz, spec.centre)
        raise ExerciseRefused(
            f"exercise {spec.name!r}: near {where}, joint {j + 1} ({robot.joint_names[j]}) reaches "
            f"{math.degrees(exc.value):.1f} deg, "
            f"{'above' if limit == 'upper' else 'below'} {_whose(robot, limit, j, exc.bound)} {limit} limit "
            f"{math.degrees(exc.bound):.1f} deg",
            reason="position_limit", exercise=spec.name, point=k, position=xyz, joint=robot.joint_names[j],
            joint_index=j, limit=limit, bound=exc.bound, value=exc.value) from None
    except PeriodTooShortError as exc:
        j = exc.joint
        vmax = limits.max_velocity[j]
        whose = "its" if vmax == robot.limits.max_velocity[j] else "its allowed"
        raise ExerciseRefused(
            f"exercise {spec.name!r}: at a period of {period:g} s joint {j + 1} ({robot.joint_names[j]}) would move "
            f"faster than {whose} speed limit {math.degrees(vmax):.0f} deg/s; the shortest period is {exc.t_min:.2f} s: "
            "give a longer period", reason="speed_limit", exercise=spec.name, joint=robot.joint_names[j],
            joint_index=j, limit="max_velocity", bound=vmax, value=vmax * exc.t_min / period,
            t_min=exc.t_min) from None
    return ExerciseBuild(
        spec=spec, motion=motion, t_min=motion.t_min(limits), t_min_robot=motion.t_min(robot.limits),
        fit_error_mm=fit.position_error * 1e3, orientation_error_deg=math.degrees(fit.orientation_error),
        harmonics=fit.harmonics, path=points, joint_path=qs, joint_names=tuple(robot.joint_names),
        max_speed_deg_s=np.degrees(motion.max_speed(period)), robot=robot.name,
        tool_rpy_deg=tuple(float(v) for v in robot.profile.tool_rpy_deg),
    )
