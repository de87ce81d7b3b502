"""The simulated arm: live rigid-body dynamics under the computed-torque controller."""

from __future__ import annotations

import numpy as np
import pytest

from motions.robots import load_robot
from motions.sim import SimulatedRobot

ROBOT = load_robot("iiwa")
Q0 = ROBOT.rest_posture
ZERO = np.zeros(7)


def test_holds_a_posture_against_gravity():
    sim = SimulatedRobot(ROBOT, dt=0.001, q0=Q0)
    for _ in range(1000):
        q, dq = sim.step(Q0, ZERO, ZERO)
    assert np.abs(q - Q0).max() < 1e-9 and np.abs(dq).max() < 1e-9
    assert np.abs(sim.tau).max() > 10.0  # gravity really is being carried (N m)


def test_unmodelled_payload_pulls_the_arm_and_the_integral_recovers():
    sim = SimulatedRobot(ROBOT, dt=0.001, q0=Q0, payload_mass=3.0)
    for _ in range(100):
        q, _ = sim.step(Q0, ZERO, ZERO)
    sag = np.abs(q - Q0).max()
    assert sag > 1e-3  # the load the controller does not know about moves the arm (rad)
    sim.settle(Q0, seconds=4.0)
    assert sim.t == 0.0
    assert np.abs(sim.q - Q0).max() < 1e-4 < sag


def test_tracks_a_smooth_reference():
    sim = SimulatedRobot(ROBOT, dt=0.001, q0=Q0)
    amp, w = np.radians(10.0), 2 * np.pi / 4.0
    worst = 0.0
    for k in range(1, 4001):
        t = k * 0.001
        q_ref = Q0 + amp * (1.0 - np.cos(w * t))        # starts at rest, like the arm
        dq_ref = amp * w * np.sin(w * t) * np.ones(7)
        ddq_ref = amp * w**2 * np.cos(w * t) * np.ones(7)
        q, _ = sim.step(q_ref, dq_ref, ddq_ref)
        worst = max(worst, np.abs(q - q_ref).max())
    assert worst < 1e-3  # rad: about |dq_ref| * dt, one control period of motion (2.7e-4 here)


def test_slow_caller_gets_a_stable_servo():
    """Called at 20 Hz the arm still settles on the reference (1 kHz servo sub-steps inside)."""
    sim = SimulatedRobot(ROBOT, dt=0.05, q0=Q0)
    target = Q0 + np.radians(5.0)
    for _ in range(60):
        q, dq = sim.step(target, ZERO, ZERO)
    assert np.all(np.isfinite(q)) and np.abs(q - target).max() < 1e-3 and np.abs(dq).max() < 1e-2
    assert sim.t == pytest.approx(3.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"dt": 0.0}, "dt"),
    ({"payload_mass": -1.0}, "payload_mass"),
    ({"ki": 1e6}, "ki must be below kp"),
    ({"q0": np.zeros(6)}, r"shape \(7,\)"),
])
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SimulatedRobot(ROBOT, **kwargs)
