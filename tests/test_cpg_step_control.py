"""Step control on a real high-harmonic motion: the biped's 50 cm / 1 s gait (60 harmonics).

With gamma = 10 and the state still far from the cycle, the phase can run hundreds of times faster
than t. Plain RK4 at 1 ms then produced acceleration jumps of ~140 rad/s^2 in one step in steady
walking (and earlier a frozen phase); the kernel now sub-steps so that the highest harmonic moves
at most MAX_HARMONIC_ADVANCE per sub-step, and detects steps beyond RK4's stability region.
"""

import numpy as np
import pytest

import cpg

biped = pytest.importorskip("experiments.biped.catalog")


def run(dt: float):
    from experiments.biped.model import joint_limits

    lib = biped.load_gaits()
    osc = cpg.BoundedOscillator(joint_limits(), cpg.Gains(B=40, K=30, D=60, gamma=10), lib["standing"].motion, dt=dt)
    osc.advance(int(round(0.5 / dt)))
    osc.set_motion(lib["walk_L50_T2"].motion, None, "nearest", blend=0.2)
    osc.advance(int(round(13.0 / dt)))
    osc.set_motion(lib["walk_L50_T1"].motion, None, "nearest", blend=0.1)
    samples = np.zeros((int(round(20.0 / dt)), 3 * 6 + 2))
    _, rows, status = osc.advance_sampled(samples.shape[0], 1, samples, 0)
    assert status == cpg.StepStatus.OK and rows == samples.shape[0]
    return osc, samples


@pytest.mark.slow
def test_high_harmonic_gait_at_1ms_has_no_acceleration_spikes_and_converges():
    osc, samples = run(1e-3)
    ddy = samples[:, 13:19]
    assert np.abs(np.diff(ddy, axis=0)).max() < 5.0        # rad/s^2 per step (was ~140 before the fix)
    assert osc.lyapunov < 1e-4
    phase_offset = samples[-1000:, 0] - (np.arange(samples.shape[0] - 1000, samples.shape[0]) + 1) * 1e-3
    assert np.ptp(phase_offset) < 5e-3                     # settled: phi - t constant
