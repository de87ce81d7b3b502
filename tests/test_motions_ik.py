"""Periodic IK: targets reached with the tool orientation held, closed joint loops, refusals."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, strategies as st

from motions.ik import IKError, solve_loop, solve_pose
from motions.paths import CirclePath, LinePath
from motions.robots import RobotProfile, Robot, ROBOTS, load_robot

ROBOT = load_robot("iiwa")


def _pose_errors(robot, q, position, rotation):
    M = robot.ee_pose(q)
    return np.linalg.norm(M.translation - position), np.linalg.norm(pin.log3(rotation.T @ M.rotation))


def test_solve_pose_reaches_target_with_tool_orientation():
    sol = solve_pose(ROBOT, [0.6, 0.0, 0.5])
    pos, rot = _pose_errors(ROBOT, sol.q, [0.6, 0.0, 0.5], ROBOT.tool_rotation)
    assert pos < 1e-9 and rot < 1e-9
    # the tool points straight down
    assert np.allclose(ROBOT.ee_pose(sol.q).rotation[:, 2], [0, 0, -1], atol=1e-9)


def test_redundancy_resolution_is_a_function_of_the_target():
    """From different start postures the same target gives the same q (the posture closest to rest)."""
    target = [0.62, 0.05, 0.48]
    a = solve_pose(ROBOT, target).q
    b = solve_pose(ROBOT, target, q_start=ROBOT.rest_posture + np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.1, 0.3])).q
    assert np.allclose(a, b, atol=1e-8)


@given(
    centre=st.tuples(st.floats(0.5, 0.65), st.floats(-0.1, 0.1), st.floats(0.4, 0.6)),
    radius=st.floats(0.02, 0.1),
    normal=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.3),
)
def test_circle_loop_closes_and_holds_orientation(centre, radius, normal):
    n = np.asarray(normal) / np.linalg.norm(normal)
    start = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    path = CirclePath(centre=centre, radius=radius, normal=tuple(n), start_direction=tuple(start))
    tau = np.arange(64) * (10.0 / 64)
    points = path.points(tau, 10.0)
    qs = solve_loop(ROBOT, points)
    for q, p in zip(qs, points):
        pos, rot = _pose_errors(ROBOT, q, p, ROBOT.tool_rotation)
        assert pos < 1e-9 and rot < 1e-9
    # closed: the sample after the last is the first (solving point 0 from the last posture lands on qs[0])
    again = solve_pose(ROBOT, points[0], q_start=qs[-1]).q
    assert np.allclose(again, qs[0], atol=1e-8)
    # and the loop is continuous: neighbouring samples are close
    assert np.max(np.abs(np.diff(np.vstack([qs, qs[:1]]), axis=0))) < 0.1


def test_one_lap_is_the_loop_a_second_lap_repeats():
    """`solve_loop` sweeps once: a second lap, each point from the one before, lands on it."""
    path = CirclePath(centre=(0.6, 0.0, 0.5), radius=0.1, normal=(1.0, 0.0, 0.0), start_direction=(0.0, 1.0, 0.0))
    tau = np.arange(128) * (8.0 / 128)
    points = path.points(tau, 8.0)
    qs = solve_loop(ROBOT, points)
    q = qs[-1]
    for k, point in enumerate(points):
        q = solve_pose(ROBOT, point, q_start=q).q
        assert np.allclose(q, qs[k], atol=1e-8), k


def test_unreachable_point_is_refused_with_the_point():
    path = LinePath(start=(0.6, 0.0, 0.5), end=(1.6, 0.0, 0.5))  # 1.6 m: beyond the iiwa's reach
    tau = np.arange(64) * (8.0 / 64)
    with pytest.raises(IKError, match=r"point \d+ \(t = [\d.]+ s\).*cannot reach") as info:
        solve_loop(ROBOT, path.points(tau, 8.0), times=tau)
    assert info.value.point is not None and info.value.point > 0
    assert info.value.residual > 1e-3


def test_joint_limit_breach_is_refused_with_point_and_joint():
    """Same iiwa with joint 1 limited to +-5 deg: a circle swinging q1 by about 9 deg is refused."""
    base = ROBOTS["iiwa"]
    lower = (-5,) + base.lower_deg[1:]
    upper = (5,) + base.upper_deg[1:]
    narrow = Robot(RobotProfile(**{**base.__dict__, "name": "iiwa_narrow", "lower_deg": lower, "upper_deg": upper}))
    path = CirclePath(centre=(0.6, 0.0, 0.5), radius=0.1)
    tau = np.arange(64) * (10.0 / 64)
    with pytest.raises(IKError, match=r"point \d+ .*joint 1 \(lbr_iiwa_joint_1\)") as info:
        solve_loop(narrow, path.points(tau, 10.0), times=tau)
    assert info.value.joint == "lbr_iiwa_joint_1"
