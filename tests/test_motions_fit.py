"""Fourier fit: exact coefficients, harmonics chosen by the end-effector tolerance."""

from __future__ import annotations

import numpy as np
import pytest

from cpg import FourierMotion
from motions.fitting import fit_loop, fourier_coefficients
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
