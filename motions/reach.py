"""The joints a box of hand positions needs: inverse kinematics over a grid that fills the box.

A patient's reach is a box of hand positions (`box_grid`: its corners, faces and inside, every
`step` m or closer). `solve_region` solves each grid point with the exercise designer's IK
(`motions.ik.solve_pose`, the tool orientation held as the exercises hold it), the start point
from the rest posture and each grid point from the one before (the grid is walked back and
forth, so neighbours follow each other), and measures, per joint, how far the hand is from that
joint's axis (the length of the hand's linear-velocity column of the Jacobian: the hand speed
one rad/s of that joint alone gives).

The IK posture is a function of the target (`motions.ik`), so the posture an exercise takes at a
point of the box is the one solved here for it; between grid points a joint moves smoothly, and
the caller adds a margin for what the grid does not see.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from motions.ik import IKError, solve_pose
from motions.robots import Robot


@dataclass(frozen=True)
class RegionSolution:
    """The IK of a region's grid.

    Attributes:
        points: (N, 3) m, the grid in the order solved.
        q: (N, n) rad, the posture at each point.
        radius: (N, n) m, the distance from each joint's axis to the hand at each point (0 for a
            joint whose axis passes through the hand).
    """

    points: np.ndarray
    q: np.ndarray
    radius: np.ndarray


class RegionUnreachable(ValueError):
    """A point of the region the hand cannot reach with the tool orientation held.

    Attributes:
        position: the point (3,) m. start: True when it is the start point itself.
        residual: how far the hand stays from it (m).
    """

    def __init__(self, message: str, *, position: Sequence[float] | np.ndarray, start: bool,
                 residual: float) -> None:
        super().__init__(message)
        self.position = np.asarray(position, dtype=np.float64)
        self.start = start
        self.residual = float(residual)


def axis_points(low: float, high: float, step: float, most: int) -> np.ndarray:
    """Evenly spaced values from `low` to `high` (m) at most `step` apart, both ends included,
    at most `most` of them (then wider apart); one value when low == high."""
    span = float(high) - float(low)
    if span <= 0:
        return np.array([float(low)])
    count = min(max(int(np.ceil(span / step - 1e-9)) + 1, 2), int(most))
    return np.linspace(float(low), float(high), count)


def box_grid(low: Sequence[float], high: Sequence[float], step: float,
             most_per_axis: int) -> np.ndarray:
    """(N, 3) m: a grid filling the axis-aligned box [low, high] (each (3,) m, low <= high),
    corners, faces and inside, at most `step` m apart along each axis (at most `most_per_axis`
    values per axis), ordered back and forth so that each point neighbours the one before."""
    xs, ys, zs = (axis_points(lo, hi, step, most_per_axis) for lo, hi in zip(low, high))
    out = []
    forward_y = forward_z = True
    for x in xs:
        for y in (ys if forward_y else ys[::-1]):
            for z in (zs if forward_z else zs[::-1]):
                out.append((x, y, z))
            forward_z = not forward_z
        forward_y = not forward_y
    return np.asarray(out, dtype=np.float64)


def axis_radii(robot: Robot, q: np.ndarray) -> np.ndarray:
    """(n,) m: the distance from each joint's axis to the hand at posture q (n,) rad, i.e. the
    hand speed (m/s) that one rad/s of that joint alone gives."""
    fid = robot.model.getFrameId(robot.ee_frame)
    jacobian = pin.computeFrameJacobian(robot.model, robot.data, np.asarray(q, dtype=np.float64),
                                        fid, pin.LOCAL_WORLD_ALIGNED)
    return np.linalg.norm(jacobian[:3], axis=0)


def solve_region(robot: Robot, start: Sequence[float], points: np.ndarray,
                 rotation: np.ndarray | None = None) -> RegionSolution:
    """The posture and the joints' distances to the hand at each of `points` (N, 3) m.

    `start` (3,) m is solved first, from the rest posture; each point then from the one before.
    rotation: the tool orientation held (3, 3), default the robot's (the exercises').

    Raises:
        RegionUnreachable: the first point (or the start) the hand cannot reach; names it.
    """
    points = np.asarray(points, dtype=np.float64)
    try:
        q = solve_pose(robot, start, rotation).q
    except IKError as exc:
        raise RegionUnreachable(str(exc), position=start, start=True,
                                residual=exc.residual) from None
    qs = np.empty((points.shape[0], robot.n))
    radii = np.empty_like(qs)
    for k, point in enumerate(points):
        try:
            q = solve_pose(robot, point, rotation, q).q
        except IKError as exc:
            raise RegionUnreachable(str(exc), position=point, start=False,
                                    residual=exc.residual) from None
        qs[k] = q
        radii[k] = axis_radii(robot, q)
    return RegionSolution(points=points, q=qs, radius=radii)


__all__ = ["RegionSolution", "RegionUnreachable", "axis_points", "axis_radii", "box_grid",
           "solve_region"]
