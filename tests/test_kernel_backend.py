"""The two implementations of the kernel (`cpg.backend`): the interpreted one (the kernel's own
source run by Python) agrees with the compiled one to rounding, step by step, through a blended
switch, a hold and a swap from one to the other mid-run; numba's cache is only read, never
filled, by `load_compiled`; `icpg warm-up` fills it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cpg
from cpg import backend

REPO = Path(__file__).resolve().parents[1]
LIMITS = cpg.JointLimits(lower=[-1.2, -0.8, -2.0], upper=[1.2, 1.4, 0.5],
                         max_velocity=[2.0, 1.5, 3.0])
GAINS = cpg.Gains(B=15, K=10, D=25, gamma=10)
LOOP = cpg.FourierMotion(offset=[0.1, 0.2, -0.7], cos=[[0.3, 0.05], [0.2, 0.0], [0.1, 0.1]],
                         sin=[[0.2, 0.0], [0.0, 0.1], [0.3, -0.05]], period=4.0, name="loop")
OTHER = cpg.FourierMotion(offset=[-0.2, 0.4, -1.0], cos=[[0.2], [0.1], [0.2]],
                          sin=[[0.1], [0.2], [0.0]], period=3.0, name="other")
#: "to rounding": the same operations in the same order; what differs is libm against LLVM's
#: lowering of a few calls, a few ulp of an O(1) state, grown a little by the dynamics
ATOL = 1e-10


def outputs(osc: cpg.BoundedOscillator) -> np.ndarray:
    return np.concatenate([osc.state, osc.y, osc.dy, osc.ddy, [osc.lyapunov, osc.t]])


def script(osc: cpg.BoundedOscillator, step: int) -> None:
    """What happens to the oscillator before step `step`: a blended switch, a hold, a period."""
    if step == 300:
        osc.set_motion(OTHER, blend=0.5)            # a blend across the swap at 500
    elif step == 1200:
        osc.set_motion(cpg.ConstantMotion(osc.y, name="hold"), blend=0.2)
    elif step == 1800:
        osc.set_motion(LOOP, period=5.0, phase_on_switch="nearest")


def run(kernel_at, steps: int = 2400, position=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Outputs after each step, the kernel of step i being kernel_at(i)."""
    for motion in (LOOP, OTHER):
        cpg.prepare(motion, LIMITS, None)
    osc = cpg.BoundedOscillator(LIMITS, GAINS, LOOP, position=list(position),
                                kernel_impl=kernel_at(0))
    rows = []
    for i in range(steps):
        if osc.kernel_impl is not kernel_at(i):
            osc.use_kernel(kernel_at(i))
        script(osc, i)
        assert osc.step() == cpg.StepStatus.OK
        rows.append(outputs(osc))
    return np.array(rows)


def test_the_interpreted_kernel_agrees_with_the_compiled_one_step_by_step() -> None:
    compiled = run(lambda i: backend.COMPILED)
    interpreted = run(lambda i: backend.interpreted())
    np.testing.assert_allclose(interpreted, compiled, rtol=0, atol=ATOL)
    assert np.isfinite(interpreted).all()


def test_a_swap_mid_run_continues_the_same_trajectory() -> None:
    """Interpreted for 500 steps (in a blend), compiled after: the compiled run's outputs."""
    compiled = run(lambda i: backend.COMPILED)
    swapped = run(lambda i: backend.interpreted() if i < 500 else backend.COMPILED)
    np.testing.assert_allclose(swapped, compiled, rtol=0, atol=ATOL)
    back = run(lambda i: backend.COMPILED if i < 900 else backend.interpreted())
    np.testing.assert_allclose(back, compiled, rtol=0, atol=ATOL)


def test_advance_and_a_still_posture_agree_too() -> None:
    """`advance` (the loop's late wakes) on both kernels; a posture reached takes the interpreted
    kernel's shortcut (only the phase moves), which stays on the compiled trajectory."""
    posture = cpg.ConstantMotion([0.3, -0.2, 0.1], name="posture")
    cpg.prepare(posture, LIMITS, None)
    results = []
    for kernel in (backend.COMPILED, backend.interpreted()):
        osc = cpg.BoundedOscillator(LIMITS, GAINS, posture, position=[0.3, -0.2, 0.1],
                                    velocity=[0.0, 0.0, 0.0], phase=1.25, t=7.0,
                                    kernel_impl=kernel)
        rows = []
        for _ in range(300):
            assert osc.advance(7) == cpg.StepStatus.OK
            rows.append(outputs(osc))
        osc.set_motion(LOOP, blend=0.3)
        for _ in range(100):
            assert osc.advance(5) == cpg.StepStatus.OK
            rows.append(outputs(osc))
        results.append(np.array(rows))
    np.testing.assert_allclose(results[1], results[0], rtol=0, atol=ATOL)
    assert abs(results[1][299, -1] - (7.0 + 2100 * 0.001)) < 1e-9       # t counted in steps


def test_oscillators_are_built_with_the_active_kernel() -> None:
    try:
        backend.use(backend.interpreted())
        assert cpg.BoundedOscillator(LIMITS, GAINS, LOOP).kernel_impl.name == "interpreted"
    finally:
        backend.use(backend.COMPILED)
    assert cpg.BoundedOscillator(LIMITS, GAINS, LOOP).kernel_impl.name == "compiled"


def _python(code: str, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)


def test_an_empty_cache_is_read_not_filled_and_the_interpreted_kernel_compiles_nothing(
        tmp_path: Path) -> None:
    code = ("from cpg import backend\n"
            "print(backend.load_compiled())\n"
            "with backend.no_compiling():\n"
            "    backend.exercise(backend.interpreted())\n"
            "print('interpreted ran')\n")
    result = _python(code, tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", "interpreted", "ran"]
    assert not any(tmp_path.rglob("*.nbi")), "numba compiled something"


@pytest.mark.install          # compiles the whole kernel from nothing, as after an install
@pytest.mark.slow
def test_warm_up_fills_the_cache_that_load_compiled_then_reads(tmp_path: Path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "PYTHONPATH": str(REPO)}
    first = subprocess.run([sys.executable, "-m", "icpg.cli", "warm-up"], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    assert "compiling the CPG kernel into" in first.stdout and "done in" in first.stdout
    assert any(tmp_path.rglob("*.nbi"))
    again = subprocess.run([sys.executable, "-m", "icpg.cli", "warm-up"], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "already compiled" in again.stdout, again
    assert _python("from cpg import backend; print(backend.load_compiled())",
                   tmp_path).stdout.strip() == "True"
