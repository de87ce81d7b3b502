"""The seven-link biped model: numpy kinematics against Pinocchio, derivatives, ZMP, dynamics."""

import math

import numpy as np
import pytest

from experiments.biped import gait
from experiments.biped import model as M

RNG = np.random.default_rng(7)


def _random_postures(count, *, flat_b=False):
    th = M.standing_reference() + RNG.uniform(-0.6, 0.6, size=(count, 6))
    if flat_b:
        th[:, 4] = math.pi / 2
    return th


@pytest.mark.parametrize("support", ["a", "b"])
def test_numpy_kinematics_match_pinocchio(support):
    chain = M.build_chain(support)
    names = (["ankle_a", "knee_a", "hip", "hip", "knee_b", "ankle_b", "toe_b"] if support == "a"
             else ["ankle_b", "knee_b", "hip", "hip", "knee_a", "ankle_a", None])
    for th in _random_postures(20, flat_b=(support == "b")):
        k = M.kinematics(th).relative_to(support)
        np.testing.assert_allclose(chain.coms(th), k.coms[0], atol=1e-12)
        np.testing.assert_allclose(chain.total_com(th), M.total_com(k.coms)[0], atol=1e-12)
        joints = chain.joint_positions(th)
        for i, name in enumerate(names):
            if name:
                np.testing.assert_allclose(joints[i], k.point(name)[0], atol=1e-12)


def test_rates_and_accelerations_match_finite_differences():
    t = np.linspace(0.0, 1.0, 2001)
    w = np.array([1.3, 0.7, 2.1, 1.1, 0.4, 1.7])
    th = M.standing_reference() + 0.3 * np.sin(np.outer(t, w))
    d1 = 0.3 * w * np.cos(np.outer(t, w))
    d2 = -0.3 * w ** 2 * np.sin(np.outer(t, w))
    k = M.kinematics(th, d1, d2)
    h = t[1] - t[0]
    fd1 = np.gradient(k.coms, h, axis=0)
    fd2 = np.gradient(fd1, h, axis=0)
    np.testing.assert_allclose(k.coms_d[5:-5], fd1[5:-5], atol=2e-5)
    np.testing.assert_allclose(k.coms_dd[5:-5], fd2[5:-5], atol=5e-3)


def test_static_zmp_is_the_com_and_masses_add_up():
    assert M.TOTAL_MASS == pytest.approx(72.0)
    th = _random_postures(5)
    k = M.kinematics(th)
    np.testing.assert_allclose(M.zmp_x(k.coms, np.zeros_like(k.coms)), M.total_com(k.coms)[:, 0], atol=1e-12)


def test_static_torques_balance_gravity():
    """With no motion the support ankle carries the gravity moment of everything above it."""
    chain = M.build_chain("a")
    for th in _random_postures(5):
        tau = chain.torques(th, np.zeros(6), np.zeros(6))
        coms = M.kinematics(th).coms[0]
        moving = M.LINK_MASSES[1:]
        moment = float(np.sum(moving * M.GRAVITY * coms[1:, 0]))
        assert tau[0] == pytest.approx(moment, rel=1e-9, abs=1e-9)


def test_paper_bounds_and_standing_posture():
    limits = M.joint_limits()
    np.testing.assert_allclose(np.degrees(limits.lower), M.LOWER_DEG)
    np.testing.assert_allclose(np.degrees(limits.upper), M.UPPER_DEG)
    np.testing.assert_allclose(np.degrees(limits.max_velocity), 180.0)
    # all links vertical is the centre of every range but theta0's
    np.testing.assert_allclose(M.standing_reference()[:5], limits.center[:5])
    stand = gait.standing_posture(0.75, math.radians(80.0))
    assert np.all(stand > limits.lower) and np.all(stand < limits.upper)
    k = M.kinematics(stand)
    assert M.total_com(k.coms)[0, 0] == pytest.approx(M.FOOT_COM, abs=1e-9)   # COM over the soles
    np.testing.assert_allclose(k.point("ankle_b")[0], [0.0, 0.0], atol=1e-12)  # feet side by side


def test_leg_ik_round_trip_and_reach_error():
    hip = np.array([[0.1, 0.75], [-0.3, 0.7], [0.2, 0.8]])
    ankle = np.array([[0.0, 0.0], [0.0, 0.03], [0.4, 0.0]])
    shank, thigh = gait.leg_ik(hip, ankle)
    knee = ankle + M.SHANK_LENGTH * np.stack([np.cos(shank), np.sin(shank)], 1)
    np.testing.assert_allclose(knee + M.THIGH_LENGTH * np.stack([np.cos(thigh), np.sin(thigh)], 1), hip, atol=1e-12)
    assert np.all(knee[:, 0] >= np.minimum(hip[:, 0], ankle[:, 0]) - 1e-12)  # knees bend forward
    with pytest.raises(ValueError, match="out of the leg's reach"):
        gait.leg_ik(np.array([[0.0, 1.0]]), np.array([[0.0, 0.0]]))


def test_bad_foot_name_is_refused():
    with pytest.raises(ValueError, match="allowed: 'a', 'b'"):
        M.build_chain("left")
    with pytest.raises(ValueError, match="allowed: 'a', 'b'"):
        M.kinematics(M.standing_reference()).relative_to("c")
