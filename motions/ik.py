"""Inverse kinematics with a constant tool orientation, and closed joint loops for periodic paths.

Each target is solved by Newton steps on the 6-D frame error (`pin.log6`), with the redundancy
(7 joints, 6 task coordinates) resolved by pulling toward the robot's rest posture in the task's
null space. At convergence the null-space component of (q - rest) is zero, which is the
first-order condition of "the posture closest to rest that reaches the target": q is then a
function of the target alone, so a closed task path gives a closed joint loop. `solve_loop`
sweeps the path once, each point started from the last solutions extrapolated along the path
(quadratically from the last three: 2 Newton steps a point, where the previous solution alone
needs 4), and checks that the loop closes: point 0 solved again after the last point lands on
its first solution (a second lap started there would repeat the first, each posture being a
function of its target).

The 6x6 systems are solved by LAPACK's Cholesky (`scipy.linalg.lapack.dposv`: J J^T is
symmetric positive definite away from a singular posture), a few microseconds each where
`numpy.linalg.solve` spends most of its time in its Python wrapper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from motions.robots import Robot

#: Converged when the position error is below this (m) ...
POSITION_TOL = 1e-10
#: ... the orientation error below this (rad) ...
ORIENTATION_TOL = 1e-10
#: ... and the null-space pull below this (rad).
NULLSPACE_TOL = 1e-9
#: Newton iterations per target before giving up.
MAX_ITERATIONS = 300
#: Fraction of the null-space offset removed per iteration.
NULLSPACE_GAIN = 1.0
#: Damping of the least-squares step (keeps steps finite near singular postures).
DAMPING = 1e-10
#: Largest joint step per iteration (rad).
MAX_STEP = 0.3
#: Point 0 solved again after the last point must land on its first solution within this (rad).
CLOSURE_TOL = 1e-7


class IKError(ValueError):
    """A target cannot be reached with the required orientation, or the solution breaks a limit.

    Attributes:
        point: index of the offending sample along the path (None for a single target).
        position: the target position (3,) m.
        joint: joint name when a joint limit is broken, else None.
        residual: remaining position error (m) when unreachable, else 0.
    """

    def __init__(self, message: str, *, point: int | None, position, joint: str | None = None, residual: float = 0.0):
        super().__init__(message)
        self.point, self.position, self.joint, self.residual = point, np.asarray(position), joint, residual


@dataclass
class PoseSolution:
    """One IK result: q (n,) rad, iterations used, final errors (m, rad)."""

    q: np.ndarray
    iterations: int
    position_error: float
    orientation_error: float


def solve_pose(robot: Robot, position, rotation: np.ndarray | None = None, q_start=None) -> PoseSolution:
    """Joint positions (n,) rad putting the end effector at `position` (3,) m with `rotation` (3, 3).

    rotation defaults to the robot's tool orientation; q_start (n,) rad to its rest posture.

    Raises:
        IKError: no convergence (unreachable with that orientation); names the residual.
    """
    model, data, fid = robot.model, robot.data, robot.model.getFrameId(robot.ee_frame)
    rotation = robot.tool_rotation if rotation is None else np.asarray(rotation, dtype=np.float64)
    position = np.asarray(position, dtype=np.float64)
    target = pin.SE3(rotation, position)
    q = np.array(robot.rest_posture if q_start is None else q_start, dtype=np.float64)
    rest = robot.rest_posture
    eye = np.eye(model.nv)
    damping = DAMPING * np.eye(6)
    pos_err = rot_err = math.inf
    for it in range(1, MAX_ITERATIONS + 1):
        pin.computeJointJacobians(model, data, q)                     # forward kinematics too
        placement = pin.updateFramePlacement(model, data, fid)
        current_to_target = placement.actInv(target)
        err = pin.log6(current_to_target).vector                      # in the end-effector frame
        gap = position - placement.translation
        pos_err = math.sqrt(float(gap @ gap))
        rot_err = math.sqrt(float(err[3:] @ err[3:]))
        J = pin.Jlog6(current_to_target) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        JJt = J @ J.T
        _, exact, info = lapack.dposv(JJt, J)                         # (J J^T)^-1 J
        if info == 0:
            null = eye - exact.T @ J                                  # exact null-space projector
        else:                                                         # singular posture
            null = eye - np.linalg.pinv(J) @ J
        pull = null @ (q - rest)
        if pos_err < POSITION_TOL and rot_err < ORIENTATION_TOL and math.sqrt(float(pull @ pull)) < NULLSPACE_TOL:
            return PoseSolution(q, it, pos_err, rot_err)
        _, damped, info = lapack.dposv(JJt + damping, J)              # (J J^T + lambda I)^-1 J
        if info != 0:
            damped = np.linalg.solve(JJt + damping, J)
        step = damped.T @ err - NULLSPACE_GAIN * pull
        norm = math.sqrt(float(step @ step))
        if norm > MAX_STEP:
            step *= MAX_STEP / norm
        q = pin.integrate(model, q, step)
    raise IKError(
        f"robot {robot.name!r}: cannot reach {np.round(position, 4).tolist()} m with the tool orientation "
        f"held: after {MAX_ITERATIONS} iterations the end effector is still {pos_err * 1e3:.3g} mm away "
        f"and {np.degrees(rot_err):.3g} deg off",
        point=None, position=position, residual=pos_err,
    )


def check_within_limits(robot: Robot, qs: np.ndarray, times: np.ndarray | None = None, points=None) -> None:
    """Raise IKError at the first sample of qs (N, n) rad outside the robot's strict position limits."""
    lower, upper = robot.limits.lower, robot.limits.upper
    bad = np.argwhere((qs <= lower) | (qs >= upper))
    if bad.size == 0:
        return
    k, j = (int(v) for v in bad[0])
    bound = lower[j] if qs[k, j] <= lower[j] else upper[j]
    details = ([f"t = {times[k]:.3f} s"] if times is not None else []) + (
        [f"at {np.round(points[k], 4).tolist()} m"] if points is not None else [])
    where = f"point {k}" + (f" ({', '.join(details)})" if details else "")
    raise IKError(
        f"robot {robot.name!r}: {where} needs joint {j + 1} ({robot.joint_names[j]}) at "
        f"{np.degrees(qs[k, j]):.2f} deg, outside its limit {np.degrees(bound):.1f} deg",
        point=k, position=points[k] if points is not None else np.full(3, np.nan), joint=robot.joint_names[j],
    )


def solve_loop(robot: Robot, points: np.ndarray, rotation: np.ndarray | None = None, times=None) -> np.ndarray:
    """Joint loop qs (N, n) rad for a closed path of points (N, 3) m, tool orientation held.

    Solves point 0 from the rest posture, then each point from the last solutions extrapolated
    (the previous one for point 1, linearly from two for point 2, quadratically from three after
    that); then solves point 0 again from the linear extrapolation past the last point and
    requires it to land on the first solution (a closed joint loop).

    Raises:
        IKError: a point is unreachable (names the point), a joint leaves its limits (names the
            point and the joint), or the loop does not close.
    """
    points = np.asarray(points, dtype=np.float64)
    count = points.shape[0]
    qs = np.empty((count, robot.n))
    qs[0] = solve_pose_at(robot, points, 0, rotation, None, times).q
    if count > 1:
        qs[1] = solve_pose_at(robot, points, 1, rotation, qs[0], times).q
    if count > 2:
        qs[2] = solve_pose_at(robot, points, 2, rotation, 2.0 * qs[1] - qs[0], times).q
    for k in range(3, count):
        qs[k] = solve_pose_at(robot, points, k, rotation, 3.0 * (qs[k - 1] - qs[k - 2]) + qs[k - 3], times).q
    start = 2.0 * qs[-1] - qs[-2] if count > 1 else qs[0]
    again = solve_pose_at(robot, points, 0, rotation, start, times).q
    gap = float(np.max(np.abs(again - qs[0])))
    if not gap < CLOSURE_TOL:
        raise IKError(
            f"robot {robot.name!r}: the joint path does not close on itself: point 0 solved again after the "
            f"last point differs from the first solution by {np.degrees(gap):.3g} deg (the redundancy "
            "resolution jumps branches)",
            point=0, position=points[0],
        )
    check_within_limits(robot, qs, times, points)
    return qs


def solve_pose_at(robot: Robot, points: np.ndarray, k: int, rotation, q_start, times=None) -> PoseSolution:
    """`solve_pose` for points[k], re-raising an unreachable target with the point index."""
    try:
        return solve_pose(robot, points[k], rotation, q_start)
    except IKError as exc:
        when = f" (t = {times[k]:.3f} s)" if times is not None else ""
        raise IKError(f"point {k}{when}: {exc}", point=k, position=points[k], residual=exc.residual) from None
