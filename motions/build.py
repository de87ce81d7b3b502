"""The library builder: spec files -> generated library JSON (`icpg motions build`).

For each spec: sample the task path over one nominal period, solve a closed joint loop by IK
with the tool orientation held, fit it with the fewest Fourier harmonics that keep the end
effector within the spec's tolerance, check the fitted motion strictly inside the position
limits and under the speed limit at its nominal period, and write `NAME.json`. The output is
deterministic (same inputs, same bytes): numbers are rounded to 12 significant digits and 12
decimals.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from cpg import ConstantMotion, FourierMotion, InfeasibleMotionError, PeriodTooShortError
from motions.fitting import fit_loop
from motions.library import LIBRARY_FORMAT, default_directory, entry_from_record
from motions.ik import IKError, check_within_limits, solve_loop, solve_pose
from motions.paths import WaypointPath
from motions.robots import Robot, load_robot
from motions.spec import MotionSpec, load_specs, spec_dir



class MotionBuildError(ValueError):
    """A spec cannot become a library motion. The message says why (which point, which joint).

    Attributes:
        motion: the motion name. point: sample index on the path, or None. joint: joint name, or None.
    """

    def __init__(self, message: str, *, motion: str, point: int | None = None, joint: str | None = None):
        super().__init__(message)
        self.motion, self.point, self.joint = motion, point, joint


def library_dir(robot: str) -> str:
    """The packaged library folder for `robot` (motions/library/<robot>)."""
    return default_directory(robot)


def _round(x: float) -> float:
    # 12 significant digits, and nothing below 1e-12 (numerical noise, e.g. joints that are 0 by
    # symmetry); + 0.0 turns -0.0 into 0.0
    return round(float(f"{x:.12g}"), 12) + 0.0


def _rounded(value):
    if isinstance(value, float):
        return _round(value)
    if isinstance(value, np.ndarray):
        return _rounded(value.tolist())
    if isinstance(value, (list, tuple)):
        return [_rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    return value


def tool_rotation(spec: MotionSpec, robot: Robot) -> np.ndarray:
    """The (3, 3) tool orientation the spec holds: its tool_rpy_deg, else the robot's default."""
    if spec.tool_rpy_deg is None:
        return robot.tool_rotation
    return pin.rpy.rpyToMatrix(*np.radians(spec.tool_rpy_deg))


def build_motion(spec: MotionSpec, robot: Robot, base_dir: str | None = None) -> dict:
    """Turn one spec into a library record (a JSON-ready dict).

    base_dir: folder that relative CSV paths in the spec are read from.

    Raises:
        MotionBuildError: unreachable point, joint limit broken (point and joint named), loop not
            closed, no fit within the tolerance, or the nominal period faster than the speed limit.
    """
    if spec.robot != robot.name:
        raise MotionBuildError(f"motion {spec.name!r} is for robot {spec.robot!r}, not {robot.name!r}", motion=spec.name)
    path = spec.path.resolved(base_dir) if isinstance(spec.path, WaypointPath) else spec.path
    rotation = tool_rotation(spec, robot)
    record: dict = {
        "format": LIBRARY_FORMAT,
        "name": spec.name,
        "robot": robot.name,
        "description": spec.description,
        "kind": spec.kind,
        "order": spec.order,
        "joint_names": list(robot.joint_names),
    }
    try:
        if spec.kind == "posture":
            solution = solve_pose(robot, path.position, rotation)
            check_within_limits(robot, solution.q[None, :], points=np.asarray([path.position]))
            motion: FourierMotion = ConstantMotion(solution.q, name=spec.name)
            record.update(
                nominal_period=None, harmonics=0, offset=solution.q, cos=[[] for _ in range(robot.n)],
                sin=[[] for _ in range(robot.n)], fit_error_mm=solution.position_error * 1e3,
                orientation_error_deg=math.degrees(solution.orientation_error), t_min=0.0,
                max_speed_deg_s=[0.0] * robot.n,
            )
        else:
            period = float(spec.period)
            tau = np.arange(spec.samples) * (period / spec.samples)
            points = path.points(tau, period)
            qs = solve_loop(robot, points, rotation, times=tau)
            try:
                fit = fit_loop(
                    robot, qs, period, lambda t: path.points(t, period), rotation=rotation,
                    tolerance=spec.tolerance_mm * 1e-3, max_harmonics=spec.max_harmonics, name=spec.name,
                )
            except ValueError as exc:
                raise MotionBuildError(str(exc), motion=spec.name) from None
            motion = fit.motion
            motion.check(robot.limits, period=period)
            record.update(
                nominal_period=period, harmonics=fit.harmonics, offset=motion.offset, cos=motion.cos,
                sin=motion.sin, fit_error_mm=fit.position_error * 1e3,
                orientation_error_deg=math.degrees(fit.orientation_error), t_min=motion.t_min(robot.limits),
                max_speed_deg_s=np.degrees(motion.max_speed(period)),
            )
    except IKError as exc:
        raise MotionBuildError(f"motion {spec.name!r}: {exc}", motion=spec.name, point=exc.point, joint=exc.joint) from None
    except InfeasibleMotionError as exc:
        joint = robot.joint_names[exc.joint]
        raise MotionBuildError(
            f"motion {spec.name!r}: the fitted joint path breaks a limit: joint {exc.joint + 1} ({joint}) reaches "
            f"{math.degrees(exc.value):.2f} deg at t = {exc.time:.3f} s, limit {math.degrees(exc.bound):.1f} deg",
            motion=spec.name, joint=joint,
        ) from None
    except PeriodTooShortError as exc:
        joint = robot.joint_names[exc.joint]
        raise MotionBuildError(
            f"motion {spec.name!r}: at its nominal period {exc.period:g} s joint {exc.joint + 1} ({joint}) would "
            f"exceed its speed limit {math.degrees(robot.limits.max_velocity[exc.joint]):.0f} deg/s; the "
            f"shortest feasible period is {exc.t_min:.3f} s: give a longer 'period'",
            motion=spec.name, joint=joint,
        ) from None
    record["tool_rpy_deg"] = list(np.degrees(pin.rpy.matrixToRpy(rotation)))
    record["task"] = path.model_dump(mode="json", exclude_none=True)
    record["samples"] = spec.samples if spec.kind == "periodic" else 1
    record["tolerance_mm"] = spec.tolerance_mm
    record = _rounded(record)
    entry_from_record(record, f"motion {spec.name!r}")  # what we write must load
    return record


def _is_library_file(path: str, robot_name: str) -> bool:
    """True for a library record of `robot_name` written by this builder (never touch other files)."""
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("format") == LIBRARY_FORMAT and data.get("robot") == robot_name


def dumps_record(record: dict) -> str:
    """JSON text of a record: one top-level key per line, values compact (stable, diff-friendly)."""
    lines = [f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in record.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


@dataclass
class BuildReport:
    """What `build_library` wrote: records, file paths, removed stale files, seconds taken."""

    records: list[dict]
    paths: list[str]
    removed: list[str]
    seconds: float


def build_library(robot_name: str, specs: str | None = None, out: str | None = None, *, progress: bool = False) -> BuildReport:
    """Build every spec in `specs` (default motions/specs/<robot>) into `out` (default motions/library/<robot>).

    Library files in `out` without a spec are removed, so the folder is exactly the specs' output.
    Nothing is written when any spec fails (the first error is raised).
    """
    start = time.perf_counter()
    robot = load_robot(robot_name)
    specs = spec_dir(robot_name) if specs is None else specs
    out = library_dir(robot_name) if out is None else out
    entries = load_specs(specs, robot_name)
    if not entries:
        raise ValueError(f"no motion specs (*.json) in {specs}")
    iterator = entries
    if progress:
        from tqdm import tqdm

        iterator = tqdm(entries, desc=f"building {robot_name} motions", unit="motion", disable=None)
    records = [build_motion(spec, robot, os.path.dirname(path)) for path, spec in iterator]
    os.makedirs(out, exist_ok=True)
    paths = []
    for record in records:
        path = os.path.join(out, f"{record['name']}.json")
        with open(path, "w") as fh:
            fh.write(dumps_record(record))
        paths.append(path)
    removed = []
    for fname in sorted(os.listdir(out)):
        full = os.path.join(out, fname)
        if fname.endswith(".json") and full not in paths and _is_library_file(full, robot_name):
            os.remove(full)
            removed.append(full)
    return BuildReport(records, paths, removed, time.perf_counter() - start)
