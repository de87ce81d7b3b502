"""Fourier motions: analytic derivatives, period scaling (erratum B), T_min, feasibility checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

import cpg
from tests.cpg_strategies import feasible_motion, limits


@st.composite
def motion_and_phase(draw):
    lim = draw(limits())
    motion, period = draw(feasible_motion(lim))
    return motion, period, draw(st.floats(-20, 20))


@given(motion_and_phase())
def test_derivatives_match_finite_differences(case):
    motion, period, phi = case
    h = 1e-5 * period
    f, f1, f2, f3 = motion.evaluate(phi, period)
    fp, f1p, f2p, _ = motion.evaluate(phi + h, period)
    fm, f1m, f2m, _ = motion.evaluate(phi - h, period)
    scale = 1.0 + np.abs(f).max()
    w = 2 * np.pi / period
    for analytic, plus, minus, order in ((f1, fp, fm, 1), (f2, f1p, f1m, 2), (f3, f2p, f2m, 3)):
        numeric = (plus - minus) / (2 * h)
        assert np.allclose(analytic, numeric, atol=1e-6 * scale * w**order * 50, rtol=1e-5), order


@given(motion_and_phase(), st.floats(0.5, 5.0))
def test_period_scaling_is_fn_of_P_phi_over_T(case, factor):
    """Erratum B: f(phi) = f_n(P phi / T), f' = (P/T) f_n', f'' = (P/T)^2 f_n''."""
    motion, _, phi = case
    P, T = motion.period, motion.period * factor
    f, f1, f2, _ = motion.evaluate(phi, T)
    fn, fn1, fn2, _ = motion.evaluate(P * phi / T, P)
    r = P / T
    assert np.allclose(f, fn, atol=1e-12)
    assert np.allclose(f1, r * fn1, atol=1e-10)
    assert np.allclose(f2, r**2 * fn2, atol=1e-9)
    # and the motion really has period T
    assert np.allclose(motion.evaluate(phi + T, T)[0], f, atol=1e-10)


@given(st.data())
def test_t_min_is_the_feasibility_edge(data):
    lim = data.draw(limits())
    motion, _ = data.draw(feasible_motion(lim))
    t_min = motion.t_min(lim)
    motion.check(lim, t_min * 1.001)                     # just above: accepted
    assert motion.is_feasible(lim, t_min * 1.001) and not motion.is_feasible(lim, t_min * 0.999)
    with pytest.raises(cpg.PeriodTooShortError) as err:
        motion.check(lim, t_min * 0.999)
    assert err.value.t_min == pytest.approx(t_min)
    assert f"{t_min:.4g}" in str(err.value)
    # T_min scales with the speed: P * max|f_n'| / v_max
    speed = motion.max_speed(motion.period)
    assert t_min == pytest.approx(motion.period * np.max(speed / lim.max_velocity), rel=1e-9)
    # the refined maximum is never below a dense sampling
    phis = np.linspace(0, motion.period, 20001)
    sampled = np.abs(motion.evaluate_many(phis, motion.period)[1]).max(axis=0)
    assert np.all(speed >= sampled - 1e-12)


def test_check_names_joint_time_and_value():
    lim = cpg.JointLimits([-1, -1], [1, 1], [5, 5])
    motion = cpg.FourierMotion([0.0, 0.5], [[0.0], [0.6]], [[0.1], [0.0]], period=2.0, name="too_far")
    with pytest.raises(cpg.InfeasibleMotionError) as err:
        motion.check(lim, 2.0)
    e = err.value
    assert e.joint == 1 and e.value == pytest.approx(1.1) and e.time == pytest.approx(0.0, abs=1e-9)
    assert "joint 2" in str(e) and "1.1" in str(e) and "upper limit 1" in str(e)


def test_theorem2_condition():
    lim = cpg.JointLimits([-1.0], [1.0], [1.0])
    slow = cpg.FourierMotion([0.0], [[0.2]], [[0.0]], period=10.0)
    assert slow.theorem2_holds(lim) and slow.theorem2_margin(lim) == pytest.approx(0.2 * 2 * np.pi / 10 / 1.0, rel=1e-3)
    # near the edge of the range the condition |b| < 1 - a^2 fails although |b| < 1
    edge = cpg.FourierMotion([0.7], [[0.25]], [[0.0]], period=2.0)
    edge.check(lim, 2.0)
    assert not edge.theorem2_holds(lim)


def test_constant_motion():
    lim = cpg.JointLimits([-1, -2], [1, 2], [1, 1])
    c = cpg.ConstantMotion([0.5, -1.0], name="rest")
    f, f1, f2, f3 = c.evaluate(3.3)
    assert np.allclose(f, [0.5, -1.0]) and not f1.any() and not f2.any() and not f3.any()
    assert c.t_min(lim) == 0.0 and c.theorem2_holds(lim) and not c.is_periodic
    with pytest.raises(cpg.InfeasibleMotionError, match="joint 1"):
        cpg.ConstantMotion([1.0, 0.0]).check(lim)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(offset=[0.0, np.nan], cos=[[0.1], [0.1]], sin=[[0], [0]], period=1.0), r"offset\[1\] \(joint 2\)"),
        (dict(offset=[0.0], cos=[[0.1, 0.2]], sin=[[0.0]], period=1.0), "cos has shape"),
        (dict(offset=[0.0], cos=[[0.1]], sin=[[0.0]], period=-1.0), "period is -1"),
        (dict(offset=[0.0], cos=[[0.1], [0.2]], sin=[[0.0], [0.0]], period=1.0), "expected 1 rows"),
    ],
)
def test_bad_motion_input(kwargs, message):
    with pytest.raises(cpg.CPGError, match=message):
        cpg.FourierMotion(**kwargs)


@given(st.data())
def test_a_period_equal_to_t_min_is_refused(data):
    """T must be strictly above T_min, even where the speed ratio at T_min rounds below 1."""
    lim = data.draw(limits())
    motion, _ = data.draw(feasible_motion(lim))
    t_min = motion.t_min(lim)
    with pytest.raises(cpg.PeriodTooShortError):
        motion.check(lim, t_min)


@pytest.mark.parametrize("period", [1e-300, 5e-324, 1e-12])
def test_absurd_periods_get_the_t_min_message_not_nan(period):
    lim = cpg.JointLimits([-1.0], [1.0], [1.0])
    motion = cpg.FourierMotion([0.0], [[0.3]], [[0.1]], period=5.0)
    with pytest.raises(cpg.PeriodTooShortError, match="shortest allowed period is") as err:
        motion.check(lim, period)
    assert "nan" not in str(err.value)
    assert np.isfinite(motion.theorem2_margin(lim, 1e-300)) or motion.theorem2_margin(lim, 1e-300) == np.inf
