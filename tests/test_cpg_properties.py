"""The properties of math.md section 6, over random trajectories and initial states (n = 1..7)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, note, strategies as st

import cpg
from cpg import kernel, reference
from tests.cpg_strategies import feasible_motion, inside_state, limits

GAINS = dict(B=15.0, K=10.0, D=25.0)


def trace(osc, steps: int) -> np.ndarray:
    """Samples [phase, y, dy, ddy, V] after every step (rows = steps)."""
    samples = np.zeros((steps, 3 * osc.n + 2))
    done, rows, status = osc.advance_sampled(steps, 1, samples, 0)
    assert status == cpg.StepStatus.OK and rows == steps
    return samples


@st.composite
def exact_case(draw):
    """A motion where Theorem 2 holds (so the exact psi is valid from every state)."""
    lim = draw(limits())
    motion, period = draw(feasible_motion(lim, theorem2_target=draw(st.floats(0.2, 0.9))))
    pos, vel = draw(inside_state(lim, 0.9))
    return lim, motion, period, pos, vel, draw(st.sampled_from([0.0, 1.0, 10.0])), draw(st.floats(0, 5))


@given(exact_case())
def test_V3_never_rises_with_exact_psi(case):
    """dV3/dt <= 0 for the continuous system. With gamma = 10 and a far start near the limits the
    phase can run hundreds of times faster than t (dphi = 1 + gamma W), and 1 ms RK4 then shows
    rises that vanish with the step (seen and checked: 0 at 0.1 ms), so the step is 0.1 ms here."""
    lim, motion, period, pos, vel, gamma, phase = case
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=gamma, p=None), motion, period, dt=1e-4,
                                position=pos, velocity=vel, phase=phase)
    assert osc.psi_mode == "exact"
    V0 = osc.lyapunov
    note(f"n={lim.n} gamma={gamma} period={period} y0/range={(pos - lim.center) / lim.half_range} "
         f"dy0/vmax={vel / lim.max_velocity} fast*dt={kernel.fast_rate(osc._aux) * osc.dt}")
    V = np.concatenate([[V0], trace(osc, 30000)[:, -1]])
    rise = np.diff(V)
    note(f"max rise {rise.max()} at t={np.argmax(rise) * osc.dt}")
    assert rise.max() <= 1e-9 * max(V0, 1e-3), (rise.max(), V0)
    assert V[-1] < 0.5 * V0 + 1e-9


@given(st.data())
def test_V1_never_rises(data):
    lim = data.draw(limits())
    motion, period = data.draw(feasible_motion(lim))
    n = lim.n
    pos = np.array(data.draw(st.lists(st.floats(-2, 2), min_size=n, max_size=n)))
    vel = np.array(data.draw(st.lists(st.floats(-2, 2), min_size=n, max_size=n)))
    gamma = data.draw(st.sampled_from([0.0, 1.0, 10.0]))
    osc = cpg.UnboundedOscillator(cpg.Gains(B=15, K=10, D=None, gamma=gamma), motion, period, dt=1e-4,
                                  position=pos, velocity=vel)  # 0.1 ms: see the V3 test
    V0 = osc.lyapunov
    V = np.concatenate([[V0], trace(osc, 20000)[:, -1]])
    assert np.diff(V).max() <= 1e-9 * max(V0, 1e-3)


def settle_steps(lim: cpg.JointLimits, dt: float, margin: float = 0.6) -> int:
    """Steps for the slowest error mode to decay ~e^-12.

    Near the trajectory e1' ~ c e2, e2' ~ -B e1 - (K + D c / B) e2 with c = J_psi / J_s1 >= (1 - margin^2)
    d_v / d_y, so the slow rate is about B c / K: the ratio speed limit / range sets the settling time.
    """
    c = (1 - margin**2) * float(np.min(lim.max_velocity / lim.half_range))
    return int(min(12.0 * GAINS["K"] / (GAINS["B"] * c), 150.0) / dt)


@st.composite
def moderate_case(draw):
    lim = draw(limits())
    motion, period = draw(feasible_motion(lim, theorem2_target=draw(st.floats(0.2, 0.6))))
    pos, vel = draw(inside_state(lim, 0.9))
    return lim, motion, period, pos, vel, draw(st.floats(0, 5))


@given(moderate_case())
def test_gamma_zero_phase_is_time_and_output_converges(case):
    lim, motion, period, pos, vel, phase = case
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=0.0), motion, period,
                                position=pos, velocity=vel, phase=phase)
    steps = settle_steps(lim, osc.dt)
    samples = trace(osc, steps)
    t = (np.arange(steps) + 1) * osc.dt
    # dphi = 1 exactly, so phi - t - phi(0) is floating-point rounding of the sums only
    assert np.abs(samples[:, 0] - (phase + t)).max() < 1e-9
    f, f1, _, _ = motion.evaluate(osc.phase, period)  # y(t) -> f(t + phi(0))
    assert np.allclose(osc.y, f, atol=1e-4 * lim.half_range.max())
    assert np.allclose(osc.dy, f1, atol=1e-3 * lim.max_velocity.max())


@given(moderate_case())
def test_aos_converges_to_the_orbit_with_a_constant_phase_offset(case):
    lim, motion, period, pos, vel, phase = case
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=10.0), motion, period, dt=2e-4,
                                position=pos, velocity=vel, phase=phase)
    assert osc.advance(settle_steps(lim, osc.dt)) == cpg.StepStatus.OK
    offset_a = osc.phase - osc.t
    osc.advance(2000)
    offset_b = osc.phase - osc.t
    assert abs(offset_b - offset_a) < 1e-6
    # distance of (y, dy) to the orbit {(f, f')}: tiny on a dense sampling of the cycle
    phis, f, f1 = motion.sample(period, 4000)
    scale_y, scale_v = lim.half_range, lim.max_velocity
    dist = np.min(np.sum(((f - osc.y) / scale_y) ** 2 + ((f1 - osc.dy) / scale_v) ** 2, axis=1))
    assert dist < 1e-5


@st.composite
def switching_case(draw):
    lim = draw(limits())
    motions = [draw(feasible_motion(lim)) for _ in range(3)]
    posture = cpg.ConstantMotion(lim.center + lim.half_range * np.array(
        draw(st.lists(st.floats(-0.8, 0.8), min_size=lim.n, max_size=lim.n))), name="rest")
    motions.append((posture, None))
    pos, vel = draw(inside_state(lim, 0.99))
    schedule = draw(st.lists(st.tuples(st.integers(1, 600), st.integers(0, 3),
                                       st.sampled_from(["keep", "nearest"]),
                                       st.sampled_from([0.0, 0.0, 0.05, 0.3])), min_size=1, max_size=6))
    return lim, motions, pos, vel, schedule, draw(st.sampled_from([0.0, 10.0])), draw(st.sampled_from(["auto", 8.0]))


@given(switching_case())
def test_bounds_hold_and_outputs_are_continuous_across_random_switches(case):
    lim, motions, pos, vel, schedule, gamma, p = case
    motion, period = motions[0]
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=gamma, p=p), motion, period,
                                position=pos, velocity=vel)
    for steps, which, phase_mode, blend in schedule:
        samples = np.zeros((steps, 3 * lim.n + 2))
        _, rows, status = osc.advance_sampled(steps, 1, samples, 0)
        assert status == cpg.StepStatus.OK
        y, dy = samples[:rows, 1:lim.n + 1], samples[:rows, lim.n + 1:2 * lim.n + 1]
        assert np.all(np.isfinite(samples[:rows]))
        assert np.all(y > lim.lower) and np.all(y < lim.upper)
        assert np.all(np.abs(dy) < lim.max_velocity)
        y_before, dy_before = osc.y, osc.dy
        new_motion, new_period = motions[which]
        osc.set_motion(new_motion, new_period, phase_mode, blend=blend)
        assert np.array_equal(osc.y, y_before) and np.array_equal(osc.dy, dy_before)  # continuous


def test_starting_next_to_a_limit_stays_inside():
    """Near a limit J_s1 -> 0 and the system is stiff (math.md section 5)."""
    lim = cpg.JointLimits([-1.0, -1.0], [1.0, 1.0], [1.0, 1.0])
    motion = cpg.FourierMotion([0.0, 0.0], [[0.3], [0.0]], [[0.0], [0.3]], period=5.0)
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=10), motion,
                                position=[1 - 1e-9, -1 + 1e-9], velocity=[0.99, -0.99])
    samples = np.zeros((5000, 3 * 2 + 2))
    assert osc.advance_sampled(5000, 1, samples, 0)[2] == cpg.StepStatus.OK  # sub-steps, not stuck
    y = samples[:, 1:3]
    assert np.all(np.isfinite(samples)) and np.all(np.abs(y) < 1.0)
    assert osc.lyapunov < 1e-6


@pytest.mark.slow
def test_printed_psi_t_makes_V3_rise():
    """Erratum A: the printed psi_t (without J_gp^-1 tanh(g_v)) breaks dV3/dt <= 0; ours keeps it."""
    lim = cpg.JointLimits([-1.5, -1.0, -2.0], [1.5, 1.0, 2.0], [1.5, 1.0, 2.0])
    motion = cpg.FourierMotion([0.2, -0.1, 0.3], [[0.4, 0.05], [0.2, 0.0], [0.5, 0.1]],
                               [[0.1, 0.0], [0.3, 0.05], [0.0, 0.2]], period=6.0)
    assert motion.theorem2_holds(lim)
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=0.0, p=None), motion,
                                position=[1.2, -0.8, -1.5], velocity=[-1.0, 0.6, 1.5])
    model, n = osc._reference_model, 3

    def printed_rhs(x, model):
        t = reference.bounded_terms(x, model)
        psi_t_printed = -2.0 / t["J_psi"] * model.d_v**2 * np.tanh(x[:n]) * np.tanh(x[n:2 * n])
        ds2 = t["ds2"] - t["psi_t"] + psi_t_printed
        return np.concatenate([t["ds1"], ds2, [t["dphi"]]]), t["V"], 0

    def V_trace(rhs, seconds=10.0, dt=0.002):
        x, V = osc.state, []
        for _ in range(int(seconds / dt)):
            x, status = reference.rk4_step(rhs, x, dt, model)
            assert status == 0
            V.append(reference.bounded_terms(x, model)["V"])
        return np.array(V)

    corrected, printed = V_trace(reference.bounded_rhs), V_trace(printed_rhs)
    assert np.diff(corrected).max() <= 1e-10
    assert np.diff(printed).max() > 1e-5            # V3 rises (seen: 1.5e-4): not a Lyapunov function any more
    assert printed[-1] > 1e-5 > 1e-9 > corrected[-1]   # and the error does not converge (seen: 1.7e-4 vs 1e-12)


@given(st.data())
def test_a_blended_switch_keeps_the_acceleration_continuous(data):
    """blend > 0: right after the switch ddy changes per step no more than it did just before it
    (plus a sliver of the plain switch's jump), where a plain switch jumps at once."""
    lim = data.draw(limits())
    (m1, T1), (m2, T2) = data.draw(feasible_motion(lim)), data.draw(feasible_motion(lim))
    phase_mode = data.draw(st.sampled_from(["keep", "nearest"]))
    n = lim.n

    def around_switch(blend):
        osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS, gamma=10.0), m1, T1, dt=1e-3)
        osc.advance(1990)
        before = trace(osc, 10)[:, 2 * n + 1:3 * n + 1]
        osc.set_motion(m2, T2, phase_mode, blend=blend)
        jump = np.abs(osc.ddy - before[-1]).max()          # change at the switch instant itself
        after = trace(osc, int(blend / osc.dt) + 100)[:, 2 * n + 1:3 * n + 1]
        natural = np.abs(np.diff(before, axis=0)).max()     # per-step change of the running motion
        first = np.abs(np.diff(np.vstack([before[-1:], after[:10]]), axis=0)).max()
        return jump, natural, first, osc

    jump, _, _, _ = around_switch(0.0)
    blend_jump, natural, first, blended = around_switch(0.3)
    note(f"plain jump {jump}, blended jump {blend_jump}, natural step {natural}, first steps {first}")
    assert blend_jump < 1e-9 * (1.0 + jump)            # the blend starts at weight 0: no jump (rounding)
    assert first <= 2.0 * natural + 0.05 * jump + 1e-9
    assert blended.blending == 1.0 and np.all(np.isfinite(blended.y))


def test_blend_weight_runs_from_0_to_1_over_the_blend_time():
    lim = cpg.JointLimits([-1.0], [1.0], [1.0])
    a = cpg.FourierMotion([0.0], [[0.3]], [[0.0]], period=5.0)
    b = cpg.ConstantMotion([0.4])
    osc = cpg.BoundedOscillator(lim, cpg.Gains(**GAINS), a, dt=1e-3)
    osc.set_motion(b, blend=0.2)
    weights = []
    for _ in range(250):
        osc.step()
        weights.append(osc.blending)
    assert weights[0] < 1e-3 and 0.4 < weights[99] < 0.6 and weights[198] < 1.0 and weights[199:] == [1.0] * 51
    assert np.all(np.diff(weights) >= 0)
    with pytest.raises(cpg.CPGError, match="blend"):
        osc.set_motion(a, blend=-1.0)

