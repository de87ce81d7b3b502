"""Robot profiles: the maintained iiwa URDF, the paper's limits, kinematics, the registry."""

from __future__ import annotations

import math
import os

import numpy as np
import pinocchio as pin
import pytest

from motions.robots import ROBOTS, RobotProfile, Robot, load_robot


@pytest.fixture(scope="module")
def iiwa() -> Robot:
    return load_robot("iiwa")


def test_iiwa_uses_pybullet_urdf_and_paper_limits(iiwa):
    import pybullet_data

    assert os.path.samefile(iiwa.urdf_path, os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf"))
    assert iiwa.joint_names == [f"lbr_iiwa_joint_{i}" for i in range(1, 8)]
    assert iiwa.ee_frame == "lbr_iiwa_link_7"
    deg = np.degrees
    assert np.allclose(deg(iiwa.limits.upper), [170, 120, 170, 120, 170, 120, 170])
    assert np.allclose(deg(iiwa.limits.lower), [-170, -120, -170, -120, -170, -120, -170])
    assert np.allclose(deg(iiwa.limits.max_velocity), 40.0)
    # the paper's limits: the same as the URDF's for q1-q6 (to its 11 printed digits), 5 deg
    # narrower for q7, and a speed limit far below the URDF's 10 rad/s
    assert np.all(iiwa.limits.upper <= iiwa.model.upperPositionLimit + 1e-9)
    assert np.all(iiwa.limits.lower >= iiwa.model.lowerPositionLimit - 1e-9)
    assert np.all(iiwa.limits.max_velocity < iiwa.model.velocityLimit)
    assert (iiwa.gains.B, iiwa.gains.K, iiwa.gains.D, iiwa.gains.gamma) == (15.0, 10.0, 25.0, 10.0)


def test_forward_kinematics_straight_up_and_consistent(iiwa):
    # all joints at zero: the arm stands straight up; the flange is on the z axis
    p0 = iiwa.forward_kinematics(np.zeros(7))
    assert np.allclose(p0[:2], 0.0, atol=1e-9) and 1.2 < p0[2] < 1.35
    rng = np.random.default_rng(3)
    qs = rng.uniform(iiwa.limits.lower, iiwa.limits.upper, size=(20, 7))
    many = iiwa.forward_kinematics_many(qs)
    for q, p in zip(qs, many):
        assert np.allclose(iiwa.forward_kinematics(q), p)
        assert np.allclose(iiwa.ee_pose(q).translation, p)


def test_ik_jacobian_matches_finite_differences(iiwa):
    """The Jacobian ik.py uses (Pinocchio's LOCAL frame Jacobian at the end-effector frame)."""
    import pinocchio as pin

    q = iiwa.rest_posture + 0.1
    J = pin.computeFrameJacobian(iiwa.model, iiwa.data, q, iiwa.model.getFrameId(iiwa.ee_frame), pin.LOCAL)
    R = iiwa.ee_pose(q).rotation
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        dp = (iiwa.forward_kinematics(q + dq) - iiwa.forward_kinematics(q - dq)) / (2 * h)
        assert np.allclose(R @ J[:3, j], dp, atol=1e-6)  # LOCAL linear part, rotated to world


def test_bad_input_is_named(iiwa):
    with pytest.raises(KeyError, match="valid robots: iiwa, panda"):
        load_robot("ur5")
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        iiwa.forward_kinematics(np.zeros(6))


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_every_registered_robot_loads(name):
    robot = load_robot(name)
    assert robot.n == len(ROBOTS[name].joint_names) == robot.limits.n
    assert np.all(robot.rest_posture > robot.limits.lower) and np.all(robot.rest_posture < robot.limits.upper)
    assert np.all(np.isfinite(robot.forward_kinematics(robot.rest_posture)))
    assert np.allclose(robot.tool_rotation @ robot.tool_rotation.T, np.eye(3))


def test_profile_with_a_missing_joint_is_refused():
    base = ROBOTS["iiwa"]
    bad = RobotProfile(**{**base.__dict__, "joint_names": base.joint_names[:6] + ("no_such_joint",)})
    with pytest.raises(ValueError, match="no_such_joint"):
        Robot(bad)


def test_kinematics_is_thread_safe(iiwa):
    """Each thread gets its own pinocchio.Data: concurrent FK gives the same answers."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(0)
    qs = rng.uniform(-1, 1, size=(200, 7))
    expected = iiwa.forward_kinematics_many(qs)
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(iiwa.forward_kinematics, qs))
    assert np.allclose(np.array(results), expected)
