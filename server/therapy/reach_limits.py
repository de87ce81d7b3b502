"""The joint bounds a patient's reach derives (`derive_limits`), for the oscillator to be bounded by.

The rules:

- positions: IK over a grid filling the region (`motions.reach`: its corners, faces and inside,
  at most `GRID_STEP_CM` apart, at most `GRID_MOST_PER_AXIS` values per axis; the tool
  orientation held as the exercises hold it, each point warm-started from the one before); per
  joint, the lowest and highest angle over the grid, widened on each side by a margin of
  `MARGIN_DEG` plus `MARGIN_FRACTION` of that joint's span (what the grid does not see between its
  points), intersected with the robot's range and widened to at least `MIN_RANGE`;
- speeds: per joint, qdot_j <= v / r_j, where v is the top hand speed and r_j the largest
  distance from joint j's axis to the hand over the grid: that joint alone then never moves the
  hand faster than v anywhere in the region; capped by the robot's own speed limit and at least
  `MIN_SPEED_LIMIT`.

The result goes through `server.limits.check_limits_of` like limits typed in. A region the arm
cannot reach, or only past the robot's own joint limits, is a 422 naming where, in cm.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from motions.words import position_text
from server.therapy.reach import Reach, offset_text
from server.validation import MIN_RANGE, MIN_SPEED_LIMIT, CommandError

if TYPE_CHECKING:
    from cpg import JointLimits
    from motions.robots import Robot

#: Grid spacing (cm) and most grid values per axis (then wider apart): <= 216 IK solutions.
GRID_STEP_CM = 5.0
GRID_MOST_PER_AXIS = 6
#: Each joint's range is widened on both sides by this (deg) ...
MARGIN_DEG = 0.5
#: ... plus this fraction of the joint's span over the grid.
MARGIN_FRACTION = 0.05


@dataclass(frozen=True)
class DerivedLimits:
    """The joint bounds a reach derives. lower, upper: (n,) rad; max_velocity: (n,) rad/s;
    points: the IK solutions they come from; seconds: how long the derivation took."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_velocity: tuple[float, ...]
    points: int
    seconds: float


def _widen(lo: float, hi: float, rlo: float, rhi: float) -> tuple[float, float]:
    """(lo, hi) rad widened about its middle to at least MIN_RANGE, kept inside (rlo, rhi)."""
    width = MIN_RANGE * (1 + 1e-9)                 # a hair over: the check is hi - lo >= MIN_RANGE
    if hi - lo >= width:
        return lo, hi
    mid = 0.5 * (lo + hi)
    lo = max(rlo, mid - 0.5 * width)
    hi = lo + width
    if hi > rhi:
        lo, hi = rhi - width, rhi
    return lo, hi


def joint_bounds(q: np.ndarray, robot_limits: JointLimits) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper), each (n,) rad, from postures q (N, n) rad: each joint's min and max, the
    margin (MARGIN_DEG + MARGIN_FRACTION of its span) on both sides, inside the robot's range,
    at least MIN_RANGE wide."""
    low, high = q.min(axis=0), q.max(axis=0)
    margin = math.radians(MARGIN_DEG) + MARGIN_FRACTION * (high - low)
    rlo = np.asarray(robot_limits.lower, dtype=np.float64)
    rhi = np.asarray(robot_limits.upper, dtype=np.float64)
    low, high = np.maximum(low - margin, rlo), np.minimum(high + margin, rhi)
    pairs = [_widen(float(a), float(b), float(c), float(d))
             for a, b, c, d in zip(low, high, rlo, rhi)]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def speed_limits(radius: np.ndarray, top_speed_m_s: float, robot_limits: JointLimits) -> np.ndarray:
    """(n,) rad/s: v / r_j (r_j the largest of radius (N, n) m over the grid), capped by the
    robot's and at least MIN_SPEED_LIMIT (a joint whose axis passes through the hand: the
    robot's)."""
    r = radius.max(axis=0)
    robot = np.asarray(robot_limits.max_velocity, dtype=np.float64)
    with np.errstate(divide="ignore"):
        v = np.where(r > 1e-9, top_speed_m_s / np.maximum(r, 1e-12), np.inf)
    return np.maximum(np.minimum(v, robot), MIN_SPEED_LIMIT)


def _unreachable(reach: Reach, position: np.ndarray, start: bool, residual_m: float) -> CommandError:
    where = ("the start point" if start else
             f"the region at {offset_text(position, reach.start_m())}")
    return CommandError(
        422, f"reach: {where}, {position_text(position)}, is out of the arm's reach with the hand "
             f"held as the exercises hold it (it stays {100 * residual_m:.1f} cm away): "
             f"{'set the start point closer' if start else 'make the region smaller there or set the start point elsewhere'}",
        {"key": "reach", "position_cm": [100.0 * float(v) for v in position]})


def _past_the_robot(reach: Reach, position: np.ndarray, joint: int, angle: float,
                    bound: float, name: str) -> CommandError:
    return CommandError(
        422, f"reach: at {offset_text(position, reach.start_m())}, {position_text(position)}, "
             f"the arm would need joint {joint + 1} at {math.degrees(angle):.1f} deg, past its own "
             f"limit {math.degrees(bound):.1f} deg: make the region smaller there or set the "
             "start point elsewhere",
        {"key": "reach", "position_cm": [100.0 * float(v) for v in position], "joint": name,
         "joint_index": joint})


def derive_limits(reach: Reach, robot: Robot, robot_limits: JointLimits) -> DerivedLimits:
    """The joint bounds of `reach` (see the module doc) for `robot` (a `motions.robots.Robot`,
    n joints) inside `robot_limits` (the robot's own, rad and rad/s).

    Raises:
        CommandError: 422 (key "reach") naming, in cm, the point out of reach or the point and
            the joint past the robot's own limit.
    """
    from motions.reach import RegionUnreachable, box_grid, solve_region

    began = time.perf_counter()
    points = box_grid(reach.low_m(), reach.high_m(), GRID_STEP_CM / 100.0, GRID_MOST_PER_AXIS)
    try:
        solved = solve_region(robot, reach.start_m(), points)
    except RegionUnreachable as exc:
        raise _unreachable(reach, exc.position, exc.start, exc.residual) from None
    rlo = np.asarray(robot_limits.lower, dtype=np.float64)
    rhi = np.asarray(robot_limits.upper, dtype=np.float64)
    bad = np.argwhere((solved.q <= rlo) | (solved.q >= rhi))
    if bad.size:
        k, j = (int(v) for v in bad[0])
        angle = float(solved.q[k, j])
        bound = float(rlo[j] if angle <= rlo[j] else rhi[j])
        raise _past_the_robot(reach, solved.points[k], j, angle, bound, robot.joint_names[j])
    lower, upper = joint_bounds(solved.q, robot_limits)
    vmax = speed_limits(solved.radius, reach.top_speed_cm_s / 100.0, robot_limits)
    return DerivedLimits(tuple(float(v) for v in lower), tuple(float(v) for v in upper),
                         tuple(float(v) for v in vmax), points=int(points.shape[0]),
                         seconds=time.perf_counter() - began)


__all__ = ["GRID_MOST_PER_AXIS", "GRID_STEP_CM", "MARGIN_DEG", "MARGIN_FRACTION", "DerivedLimits",
           "derive_limits", "joint_bounds", "speed_limits"]
