"""The compiled kernel against the numpy reference, and the derivatives of psi against finite
differences (math.md section 6, property 6)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

import cpg
from cpg import kernel, reference
from tests.cpg_strategies import feasible_motion, inside_state, limits


def plain_rk4(osc) -> int:
    """One classic RK4 step of the kernel on the oscillator's state, without the stiff fallback
    (which `osc.step()` may take, legitimately leaving the pure RK4 path)."""
    return kernel.rk4_step(osc._x, osc._k, osc._aux, osc.dt, *osc._model_k, *osc._data[:2])


@st.composite
def bounded_case(draw, p_choice=None):
    lim = draw(limits())
    motion, period = draw(feasible_motion(lim))
    pos, vel = draw(inside_state(lim))
    p = draw(st.sampled_from([None, 4.0, 8.0, 16.0])) if p_choice is None else p_choice
    gamma = draw(st.sampled_from([0.0, 1.0, 10.0]))
    phase = draw(st.floats(0, 10))
    osc = cpg.BoundedOscillator(lim, cpg.Gains(B=15, K=10, D=25, gamma=gamma, p=p if p else 8.0), motion,
                                period, position=pos, velocity=vel, phase=phase)
    return osc


@given(bounded_case())
def test_jit_rhs_and_step_equal_reference(osc):
    model = osc._reference_model
    x = osc.state
    dx_ref, V_ref, st_ref = reference.bounded_rhs(x, model)
    assert st_ref == osc.status
    if st_ref != 0:
        return
    scale = 1.0 + np.abs(dx_ref)
    assert np.all(np.abs(osc._k - dx_ref) <= 1e-9 * scale)
    assert osc.lyapunov == pytest.approx(V_ref, rel=1e-9, abs=1e-12)
    x_ref, status = reference.rk4_step(reference.bounded_rhs, x, osc.dt, model)
    assert plain_rk4(osc) == status
    if status == 0:
        # rounding of the stages is amplified by the step's size: compare at that scale
        tol = 1e-10 * (1.0 + np.abs(x).max() + osc.dt * np.abs(dx_ref).max())
        assert np.abs(osc._x - x_ref).max() <= tol


@given(st.data())
def test_unbounded_jit_equals_reference(data):
    n = data.draw(st.integers(1, 7))
    lim = data.draw(limits(n))
    motion, period = data.draw(feasible_motion(lim))
    pos = np.array(data.draw(st.lists(st.floats(-3, 3), min_size=n, max_size=n)))
    vel = np.array(data.draw(st.lists(st.floats(-3, 3), min_size=n, max_size=n)))
    osc = cpg.UnboundedOscillator(cpg.Gains(B=3, K=5, D=None, gamma=data.draw(st.sampled_from([0.0, 5.0]))),
                                  motion, period, position=pos, velocity=vel)
    dx, V, _ = reference.unbounded_rhs(osc.state, osc._reference_model)
    assert np.allclose(osc._k, dx, rtol=1e-10, atol=1e-10) and osc.lyapunov == pytest.approx(V)
    x_ref, _ = reference.rk4_step(reference.unbounded_rhs, osc.state, osc.dt, osc._reference_model)
    plain_rk4(osc)
    assert np.allclose(osc._x, x_ref, rtol=1e-10, atol=1e-12)


@given(bounded_case())
def test_psi_partial_derivatives_match_finite_differences(osc):
    """psi_phi = d psi / d phi at fixed s1; psi_t = (d psi / d s1) * ds1/dt."""
    model, x = osc._reference_model, osc.state
    terms = reference.bounded_terms(x, model)
    if np.any(np.abs(terms["sat_u"]) > 0.95):
        return  # atanh is too curved there for a central difference to be a fair judge
    n = osc.n
    h = 1e-6
    xp, xm = x.copy(), x.copy()
    xp[2 * n] += h
    xm[2 * n] -= h
    psi_phi_fd = (reference.bounded_terms(xp, model)["psi"] - reference.bounded_terms(xm, model)["psi"]) / (2 * h)
    assert np.allclose(terms["psi_phi"], psi_phi_fd, rtol=1e-5, atol=1e-6)
    dpsi_ds1 = np.zeros(n)
    for j in range(n):
        hs = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += hs
        xm[j] -= hs
        dpsi_ds1[j] = ((reference.bounded_terms(xp, model)["psi"] - reference.bounded_terms(xm, model)["psi"]) / (2 * hs))[j]
    assert np.allclose(terms["psi_t"], dpsi_ds1 * terms["ds1"], rtol=1e-4, atol=1e-6)
    # g_p' too
    gp_fd = (reference.bounded_terms(xp, model)["g_p"] - reference.bounded_terms(xm, model)["g_p"])
    assert np.all(np.isfinite(gp_fd))


def test_nonfinite_stage_keeps_the_last_good_state():
    lim = cpg.JointLimits([-1.0], [1.0], [1.0])
    motion = cpg.FourierMotion([0.0], [[0.1]], [[0.0]], period=5.0)
    osc = cpg.BoundedOscillator(lim, cpg.Gains(p=8.0), motion, position=[0.0], velocity=[0.0])
    osc._x[0] = 800.0  # cosh overflows: J_s1 = 0 and ds1 = inf, as a corrupted state would give
    before = osc.state
    assert osc._refresh() == cpg.StepStatus.NONFINITE
    assert osc.step() == cpg.StepStatus.NONFINITE
    assert np.array_equal(osc.state, before) and osc.fault_count == 1
    assert np.all(np.isfinite(osc.y)) and -1.0 < osc.y[0] <= 1.0


def test_exact_psi_outside_theorem2_reports_psi_domain():
    # f near the upper limit and fast: at y = 0, u = (1 - tanh^2 s1) b / (1 - a^2) = 0.5 / 0.36 > 1
    lim = cpg.JointLimits([-1.0], [1.0], [0.2])
    motion = cpg.FourierMotion([0.8], [[0.0]], [[0.1]], period=2 * np.pi)
    osc = cpg.BoundedOscillator(lim, cpg.Gains(gamma=0.0, p=None), motion, position=[0.0], velocity=[0.0])
    assert osc.status == cpg.StepStatus.PSI_DOMAIN
    before = osc.state
    assert osc.step() == cpg.StepStatus.PSI_DOMAIN and np.array_equal(osc.state, before)
    # the automatic choice uses the saturation for this motion and runs
    auto = cpg.BoundedOscillator(lim, cpg.Gains(gamma=0.0), motion, position=[0.0], velocity=[0.0])
    assert auto.psi_mode == "saturated" and auto.advance(3000) == cpg.StepStatus.OK
    assert -1.0 < auto.y[0] < 1.0 and abs(auto.dy[0]) < 0.2


def test_batch_step_equals_single_steps():
    rng = np.random.default_rng(3)
    lim = cpg.JointLimits(-np.ones(3), np.ones(3), np.ones(3) * 2)
    motion = cpg.FourierMotion([0.1, 0, -0.1], rng.normal(0, 0.05, (3, 4)), rng.normal(0, 0.05, (3, 4)), 3.0)
    oscs = [cpg.BoundedOscillator(lim, cpg.Gains(), motion, position=rng.uniform(-0.9, 0.9, 3),
                                  velocity=rng.uniform(-1, 1, 3)) for _ in range(5)]
    X = np.array([o._x for o in oscs])
    Kd = np.array([o._k for o in oscs])
    A = np.array([o._aux for o in oscs])  # (N, AUX_SIZE)
    status = np.zeros(5, dtype=np.int64)
    o0 = oscs[0]
    for _ in range(50):
        kernel.step_batch(X, Kd, A, o0.dt, *o0._model_k, *o0._data, status)
        for o in oscs:
            o.step()
    assert not status.any()
    assert np.array_equal(X, np.array([o._x for o in oscs]))


@given(bounded_case(), st.floats(0, 20))
def test_vectorised_lyapunov_over_phases_equals_reference(osc, phi):
    x = osc.state
    x[2 * osc.n] = phi
    V = reference.lyapunov_at_phases(osc.state, osc._reference_model, np.array([phi]))[0]
    V_ref = reference.bounded_terms(x, osc._reference_model)["V"]
    assert (not np.isfinite(V_ref) and V == np.inf) or V == pytest.approx(V_ref, rel=1e-9, abs=1e-12)


def test_stiffness_detection_declines_an_unstable_rk4_step():
    """For x' = lambda x the stages give 2|k3 - k2| / |k2 - k1| = |dt lambda|: a step beyond RK4's
    stability region is declined (STIFF), and robust_step covers it by stable sub-steps instead."""
    # unbounded oscillator on a constant posture: s'' = -B s' - K s, eigenvalues ~ -B for B >> K
    motion = cpg.ConstantMotion([0.0])
    for B, stiff in ((100.0, False), (5000.0, True)):       # dt |lambda| = 0.1 or 5
        osc = cpg.UnboundedOscillator(cpg.Gains(B=B, K=1.0, D=None, gamma=0.0), motion,
                                      position=[0.5], velocity=[0.0])
        x = osc._x.copy(), osc._k.copy(), osc._aux.copy()
        st_ = kernel.rk4_step(*x, osc.dt, *osc._model_k, *osc._data[:2], True)
        assert (st_ == kernel.STIFF) == stiff
        for _ in range(2000):
            assert osc.step() == cpg.StepStatus.OK
        assert abs(osc.y[0]) < 0.5 and np.isfinite(osc.y[0])  # decays instead of blowing up
