"""Fourier fit: exact coefficients, harmonics chosen by the end-effector tolerance."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cpg import FourierMotion
from motions.fitting import ee_errors, fit_loop, fourier_coefficients, rotation_angles
from motions.ik import solve_loop
from motions.paths import CirclePath, WaypointPath
from motions.robots import load_robot

ROBOT = load_robot("iiwa")


def test_coefficients_recover_a_known_series():
    rng = np.random.default_rng(1)
    offset, cos, sin = rng.normal(size=3), rng.normal(size=(3, 5)), rng.normal(size=(3, 5))
    truth = FourierMotion(offset, cos, sin, period=4.0)
    N = 64
    _, samples, _ = truth.sample(count=N)
    o, c, s = fourier_coefficients(samples)
    assert np.allclose(o, offset) and np.allclose(c[:, :5], cos) and np.allclose(s[:, :5], sin)
    assert np.allclose(c[:, 5:], 0, atol=1e-12) and np.allclose(s[:, 5:], 0, atol=1e-12)
    assert c.shape[1] == (N - 1) // 2


def _circle_loop(samples=128, period=10.0, path=None):
    path = path or CirclePath(centre=(0.6, 0.0, 0.5), radius=0.1)
    tau = np.arange(samples) * (period / samples)
    return path, solve_loop(ROBOT, path.points(tau, period))


def test_fewest_harmonics_meeting_the_tolerance():
    path, qs = _circle_loop()
    desired = lambda t: path.points(t, 10.0)  # noqa: E731
    fit = fit_loop(ROBOT, qs, 10.0, desired, rotation=ROBOT.tool_rotation, tolerance=0.05e-3,
                   max_harmonics=40, name="c")
    assert fit.position_error <= 0.05e-3
    assert len(fit.errors) == fit.harmonics
    assert all(e > 0.05e-3 for e in fit.errors[:-1])  # one harmonic fewer would not do
    # checked independently on a grid the fit never saw: still within the tolerance
    tau = np.linspace(0, 10.0, 1777, endpoint=False)
    f = fit.motion.evaluate_many(tau)[0]
    err = np.linalg.norm(ROBOT.forward_kinematics_many(f) - desired(tau), axis=1).max()
    assert err <= 0.05e-3 * 1.02
    # a tighter tolerance needs more harmonics
    tight = fit_loop(ROBOT, qs, 10.0, desired, rotation=ROBOT.tool_rotation, tolerance=1e-6,
                     max_harmonics=40, name="c")
    assert tight.harmonics > fit.harmonics and tight.position_error <= 1e-6


def test_no_fit_within_max_harmonics_is_refused():
    square = WaypointPath(waypoints=((0.68, -0.08, 0.5), (0.68, 0.08, 0.5), (0.52, 0.08, 0.5), (0.52, -0.08, 0.5)))
    path, qs = _circle_loop(path=square)
    with pytest.raises(ValueError, match=r"no Fourier fit with at most 2 harmonics.*best was"):
        fit_loop(ROBOT, qs, 10.0, lambda t: path.points(t, 10.0), rotation=ROBOT.tool_rotation,
                 tolerance=0.05e-3, max_harmonics=2, name="square")


def test_the_harmonics_rejected_early_and_the_error_of_the_one_kept_on_the_whole_grid():
    """A fit beyond the tolerance stops its check early; the one kept is checked everywhere."""
    path, qs = _circle_loop()
    desired = lambda t: path.points(t, 10.0)  # noqa: E731
    fit = fit_loop(ROBOT, qs, 10.0, desired, rotation=ROBOT.tool_rotation, tolerance=0.05e-3,
                   max_harmonics=40, name="c")
    whole = ee_errors(ROBOT, fit.motion, desired, ROBOT.tool_rotation, 4 * qs.shape[0])
    assert (fit.position_error, fit.orientation_error) == whole
    offset, cos, sin = fourier_coefficients(qs)
    for m, found in enumerate(fit.errors[:-1], start=1):
        motion = FourierMotion(offset, cos[:, :m], sin[:, :m], period=10.0)
        full = ee_errors(ROBOT, motion, desired, ROBOT.tool_rotation, 4 * qs.shape[0])[0]
        assert 0.05e-3 < found <= full


def test_rotation_angles_are_log3s():
    rng = np.random.default_rng(2)
    rotations = np.array([pin.exp3(rng.normal(size=3) * scale)
                          for scale in (1e-9, 1e-5, 0.1, 1.0, 2.5) for _ in range(20)])
    expected = [np.linalg.norm(pin.log3(r)) for r in rotations]
    assert np.allclose(rotation_angles(rotations), expected, rtol=1e-9, atol=1e-15)
