"""Exercises designed live from a form: a shape and its size -> a periodic joint motion.

A therapist fills in a shape (circle, line, figure-eight), its size, centre and plane, and a
period; `build_exercise` turns it into a `cpg.FourierMotion` with the library's pipeline:
sample the task path over one period (`motions.paths`), solve a closed joint loop by IK with the
tool orientation held (`motions.ik.solve_loop`, the robot's default tool orientation, as the
library's circles), fit it with the fewest Fourier harmonics that keep the end effector within
the tolerance (`motions.fitting.fit_loop`), then check the fitted motion against the given
limits (the robot's, or a patient's narrower ones). What cannot be done is refused with an
`ExerciseRefused` naming the point (index and xyz) and the joint and limit.

Planes (world frame; x forward from the robot, y lateral, z up):

- "horizontal": spanned by e1 = x and e2 = y (normal +z).
- "vertical": the plane x = const facing the robot, spanned by e1 = z and e2 = y.
- "tilted": the horizontal plane turned about the lateral y axis by `tilt_deg`: e1 =
  (cos t, 0, sin t), e2 = y; tilt 0 is horizontal, 90 is vertical, a positive tilt raises the
  far (+x) side.

Shapes, with theta = 2 pi tau / period:

- circle: centre + radius (cos theta e1 + sin theta e2), constant speed.
- line: from centre - length/2 d to centre + length/2 d and back (`motions.paths.LinePath`:
  zero speed at both ends), d the unit `direction`.
- figure_eight: a lemniscate of Gerono, centre + size/2 sin(theta) e2 + size/4 sin(2 theta) e1:
  `size` wide along e2 (lateral), size/2 along e1, crossing itself at the centre.

Builds can take a second: `build_in_worker` / `submit_build` run them in a separate process
(a lazily created one-worker `ProcessPoolExecutor`, spawn context), so neither a service's event
loop nor its real-time loop process ever builds; `start_worker` spawns and warms it up ahead of
the first request.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from cpg import FourierMotion, InfeasibleMotionError, JointLimits, PeriodTooShortError

Vector3 = tuple[float, float, float]
Plane = Literal["horizontal", "vertical", "tilted"]

#: Default IK samples per period (as the library's specs).
DEFAULT_SAMPLES = 256
#: Default end-effector fit tolerance (mm), as the library's specs.
DEFAULT_TOLERANCE_MM = 0.05


class _ExerciseBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str = Field(pattern=r"^[a-z][a-z0-9_]{0,63}$", description="motion name (lower case, digits, _)")
    robot: str = Field(default="iiwa", description="robot profile (motions.robots.ROBOTS)")
    centre: Vector3 = Field(description="centre of the shape [x, y, z] in m, world frame")
    period: float = Field(gt=0, le=600, description="nominal period (s): one repetition")
    samples: int = Field(default=DEFAULT_SAMPLES, ge=32, le=4096, description="IK samples per period")
    tolerance_mm: float = Field(default=DEFAULT_TOLERANCE_MM, gt=0, le=10, description="end-effector fit tolerance (mm)")
    max_harmonics: int = Field(default=40, ge=1, le=500)


class _PlanarBase(_ExerciseBase):
    plane: Plane = Field(description="horizontal | vertical | tilted")
    tilt_deg: float | None = Field(default=None, ge=-90, le=90,
                                   description="tilt of a 'tilted' plane about the lateral y axis (deg)")

    @model_validator(mode="after")
    def _tilt(self):
        if self.plane == "tilted" and self.tilt_deg is None:
            raise ValueError("plane 'tilted' needs tilt_deg (deg, -90..90; 0 is horizontal, 90 vertical)")
        if self.plane != "tilted" and self.tilt_deg is not None:
            raise ValueError(f"tilt_deg applies only to plane 'tilted', not {self.plane!r}: remove it or set plane to 'tilted'")
        return self

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e1, e2, n): the plane's orthonormal in-plane axes and normal n = e1 x e2 (see the module doc)."""
        return plane_basis(self.plane, self.tilt_deg)


class CircleExercise(_PlanarBase):
    """A circle of `radius` (m) about `centre` in `plane`, one turn per period at constant speed."""

    shape: Literal["circle"] = "circle"
    radius: float = Field(gt=0, le=0.5, description="radius (m)")


class LineExercise(_ExerciseBase):
    """A straight reach of `length` (m) through `centre` along `direction`, there and back per period."""

    shape: Literal["line"] = "line"
    length: float = Field(gt=0, le=1.0, description="length (m)")
    direction: Vector3 = Field(description="direction [x, y, z] (any non-zero length)")

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v: Vector3) -> Vector3:
        if not float(np.linalg.norm(v)) > 1e-9:
            raise ValueError("direction must be a non-zero vector [x, y, z]")
        return v


class FigureEightExercise(_PlanarBase):
    """A figure-eight `size` (m) wide (lateral axis e2) and size/2 high (e1), centred at `centre`."""

    shape: Literal["figure_eight"] = "figure_eight"
    size: float = Field(gt=0, le=1.0, description="overall width (m)")


ExerciseSpec = Annotated[Union[CircleExercise, LineExercise, FigureEightExercise], Field(discriminator="shape")]
EXERCISE_SPEC = TypeAdapter(ExerciseSpec)


def parse_exercise(data: dict) -> CircleExercise | LineExercise | FigureEightExercise:
    """Validate a form/JSON body into a spec. Raises pydantic.ValidationError (each error names its field)."""
    return EXERCISE_SPEC.validate_python(data)


def plane_basis(plane: str, tilt_deg: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e1, e2, n) of a plane, each (3,): see the module docstring."""
    if plane == "horizontal":
        t = 0.0
    elif plane == "vertical":
        t = math.pi / 2
    elif plane == "tilted":
        if tilt_deg is None:
            raise ValueError("plane 'tilted' needs tilt_deg")
        t = math.radians(tilt_deg)
    else:
        raise ValueError(f"plane is {plane!r}; allowed: 'horizontal', 'vertical', 'tilted'")
    e1 = np.array([math.cos(t), 0.0, math.sin(t)])
    e2 = np.array([0.0, 1.0, 0.0])
    return e1, e2, np.cross(e1, e2)


@dataclass(frozen=True)
class FigureEightPath:
    """centre + size/2 sin(theta) e2 + size/4 sin(2 theta) e1, theta = 2 pi tau / period (m)."""

    centre: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    size: float

    def points(self, tau, period: float) -> np.ndarray:
        """(N, 3) m at phases tau (N,) s."""
        tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
        theta = 2.0 * math.pi * tau / period
        return (self.centre + np.outer(0.5 * self.size * np.sin(theta), self.e2)
                + np.outer(0.25 * self.size * np.sin(2.0 * theta), self.e1))


def task_path(spec) -> object:
    """The spec's task-space path: an object with points(tau (N,) s, period s) -> (N, 3) m."""
    from motions.paths import CirclePath, LinePath

    centre = np.asarray(spec.centre, dtype=np.float64)
    if isinstance(spec, CircleExercise):
        e1, e2, n = spec.basis()
        return CirclePath(centre=tuple(centre), radius=spec.radius, normal=tuple(n), start_direction=tuple(e1))
    if isinstance(spec, LineExercise):
        d = np.asarray(spec.direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        half = 0.5 * spec.length * d
        return LinePath(start=tuple(centre - half), end=tuple(centre + half))
    if isinstance(spec, FigureEightExercise):
        e1, e2, _ = spec.basis()
        return FigureEightPath(centre=centre, e1=e1, e2=e2, size=float(spec.size))
    raise TypeError(f"not an exercise spec: {type(spec).__name__}")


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
                 position=None, joint: str | None = None, joint_index: int | None = None,
                 limit: str | None = None, bound: float | None = None, value: float | None = None,
                 t_min: float | None = None):
        super().__init__(message)
        self.message, self.reason, self.exercise = message, reason, exercise
        self.point = point
        self.position = None if position is None else [float(v) for v in position]
        self.joint, self.joint_index, self.limit = joint, joint_index, limit
        self.bound = None if bound is None else float(bound)
        self.value = None if value is None else float(value)
        self.t_min = None if t_min is None else float(t_min)

    def to_dict(self) -> dict:
        """JSON-ready fields (for a 422 body): message, reason, exercise, point, position, joint, ..."""
        return {k: getattr(self, k) for k in (
            "message", "reason", "exercise", "point", "position", "joint", "joint_index", "limit", "bound",
            "value", "t_min")}

    def __reduce__(self):  # keyword-only fields: pickle them explicitly (the worker sends refusals back)
        fields = self.to_dict()
        message = fields.pop("message")
        return (_rebuild_refusal, (message, fields))


def _rebuild_refusal(message: str, fields: dict) -> ExerciseRefused:
    return ExerciseRefused(message, **fields)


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

    spec: CircleExercise | LineExercise | FigureEightExercise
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

    def library_record(self, *, order: int = 1000) -> dict:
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


def _plane_words(spec) -> str:
    if spec.plane == "tilted":
        return f"in a plane tilted {spec.tilt_deg:g} deg"
    return f"in the {spec.plane} plane"


def describe(spec) -> str:
    """One line in plain words, e.g. "circle of radius 7 cm in a plane tilted 30 deg around (60, 0, 50) cm, 8 s"."""
    c = ", ".join(f"{100 * v:g}" for v in spec.centre)
    if isinstance(spec, CircleExercise):
        what = f"circle of radius {100 * spec.radius:g} cm {_plane_words(spec)}"
    elif isinstance(spec, LineExercise):
        d = np.asarray(spec.direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        what = f"line of {100 * spec.length:g} cm along ({', '.join(f'{v:.2f}' for v in d)}), there and back"
    else:
        what = f"figure-eight {100 * spec.size:g} cm wide {_plane_words(spec)}"
    return f"{what} around ({c}) cm, one repetition every {spec.period:g} s"


_ROBOTS: dict = {}
_ROBOTS_LOCK = threading.Lock()


def _robot(name: str):
    from motions.robots import load_robot

    with _ROBOTS_LOCK:
        if name not in _ROBOTS:
            _ROBOTS[name] = load_robot(name)
        return _ROBOTS[name]


def _effective_limits(robot, limits: JointLimits | None) -> JointLimits:
    """The given limits intersected with the robot's (a limit is never wider than the robot's)."""
    if limits is None:
        return robot.limits
    if limits.n != robot.n:
        raise ValueError(f"limits have {limits.n} joints but robot {robot.name!r} has {robot.n}")
    return JointLimits(np.maximum(limits.lower, robot.limits.lower), np.minimum(limits.upper, robot.limits.upper),
                       np.minimum(limits.max_velocity, robot.limits.max_velocity))


def _whose(robot, limit: str, j: int, bound: float) -> str:
    """"its" for the robot's own limit, "its allowed" for a narrower one (a patient's)."""
    own = robot.limits.lower[j] if limit == "lower" else robot.limits.upper[j]
    return "its" if bound == own else "its allowed"


def _position_refusal(spec, robot, qs: np.ndarray, points: np.ndarray, limits: JointLimits, first: int = 0):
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
        f"exercise {spec.name!r}: point {k} of {len(points)} at ({xyz[0]:.3f}, {xyz[1]:.3f}, {xyz[2]:.3f}) m "
        f"needs joint {j + 1} ({robot.joint_names[j]}) at {math.degrees(qs[r, j]):.1f} deg, "
        f"{'below' if below else 'above'} {_whose(robot, limit, j, bound)} {limit} limit {math.degrees(bound):.1f} deg",
        reason="position_limit", exercise=spec.name, point=k, position=xyz, joint=robot.joint_names[j],
        joint_index=j, limit=limit, bound=bound, value=qs[r, j],
    )


def build_exercise(spec, limits: JointLimits | None = None, robot=None) -> ExerciseBuild:
    """Build `spec` into a periodic joint motion checked against `limits` (in this process).

    Args:
        spec: a CircleExercise, LineExercise or FigureEightExercise (or a dict: `parse_exercise`).
        limits: cpg.JointLimits (rad, rad/s): the robot's (None) or a patient's narrower ones; they
            are intersected with the robot's.
        robot: a motions.robots.Robot (default: spec.robot, loaded once per process).

    Raises:
        ExerciseRefused: a point out of reach, a joint outside its limit (point, xyz, joint and
            limit named), the period at or below T_min (joint and T_min named), or no fit.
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
        where = (f"point {k} of {len(points)} at ({xyz[0]:.3f}, {xyz[1]:.3f}, {xyz[2]:.3f}) m" if k is not None
                 else "the path")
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
            raise ExerciseRefused(f"exercise {spec.name!r}: {where} needs joint {j + 1} ({exc.joint}) outside its "
                                  "limit", reason="position_limit", exercise=spec.name, point=k, position=xyz,
                                  joint=exc.joint, joint_index=j) from None
        if exc.residual > 0:
            raise ExerciseRefused(
                f"exercise {spec.name!r}: {where} is out of reach with the tool orientation held "
                f"(the end effector stays {exc.residual * 1e3:.0f} mm away): make the shape smaller or move its "
                "centre closer", reason="unreachable", exercise=spec.name, point=k, position=xyz) from None
        raise ExerciseRefused(f"exercise {spec.name!r}: {exc}", reason="not_closed", exercise=spec.name,
                              point=k, position=xyz) from None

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
        raise ExerciseRefused(
            f"exercise {spec.name!r}: near point {k} of {len(points)} at ({xyz[0]:.3f}, {xyz[1]:.3f}, {xyz[2]:.3f}) m "
            f"joint {j + 1} ({robot.joint_names[j]}) reaches {math.degrees(exc.value):.1f} deg, "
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


# -- the worker process -----------------------------------------------------------------------

_POOL: ProcessPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _exit_with_parent(parent: int) -> None:
    """Worker thread: end the worker when the process that started it is gone (killed)."""
    import time

    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(0)


def _worker_init(robots: tuple[str, ...], parent: int) -> None:
    # `parent` comes from the process that made the pool: it may be gone before this runs
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    for name in robots:  # import Pinocchio, load the model: the first build pays nothing of it
        _robot(name)


def _worker_ready() -> bool:
    return True


def _pool(robots: tuple[str, ...] = ("iiwa",)) -> ProcessPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_worker_init,
                                        initargs=(robots, os.getpid()))
        return _POOL


def start_worker(robots: tuple[str, ...] = ("iiwa",), timeout: float = 120.0) -> None:
    """Spawn the build worker now and wait until it has loaded `robots` (call once at service start)."""
    _pool(robots).submit(_worker_ready).result(timeout)


def worker_pid(timeout: float = 120.0) -> int:
    """The build worker's process id (starting the worker if none runs)."""
    import os

    return int(_pool().submit(os.getpid).result(timeout))


def submit_build(spec, limits: JointLimits | None = None) -> Future:
    """Start `build_exercise(spec, limits)` in the worker process; a Future of an ExerciseBuild.

    From asyncio: `await asyncio.wrap_future(submit_build(spec, limits))`. The future raises what
    the build raises (ExerciseRefused with its fields). A worker that died is replaced on the next call.
    """
    global _POOL
    try:
        return _pool().submit(build_exercise, spec, limits)
    except BrokenProcessPool:
        with _POOL_LOCK:
            _POOL = None
        return _pool().submit(build_exercise, spec, limits)


def build_in_worker(spec, limits: JointLimits | None = None, timeout: float | None = 120.0) -> ExerciseBuild:
    """`build_exercise` in the worker process (blocking): same result, same refusals.

    A worker that died (before or during the build) is replaced and the build tried once more.

    Raises:
        ExerciseRefused: as build_exercise. TimeoutError: no result within `timeout` s.
        concurrent.futures.process.BrokenProcessPool: the worker died twice on this build.
    """
    global _POOL
    for attempt in (1, 2):
        future = submit_build(spec, limits)
        try:
            return future.result(timeout)
        except BrokenProcessPool:
            with _POOL_LOCK:
                _POOL = None
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def shutdown_worker() -> None:
    """Stop the worker process (a later build starts a new one)."""
    global _POOL
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)
