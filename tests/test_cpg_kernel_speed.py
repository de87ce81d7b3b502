"""What the kernel's speed-ups rest on, checked without timing anything: the saturation by pow
(p not a power of two) as well as by squarings and roots, the written-out linear solve, and
`icpg simulate` starting numba without scipy while leaving scipy importable."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import cpg
from cpg import kernel, reference
from cpg.kernel.steps import _solve


@pytest.mark.parametrize("p", [1.0, 2.0, 3.0, 6.0, 8.0, 12.5, 64.0, 128.0])
def test_saturated_rhs_equals_reference_for_every_form_of_p(p):
    # powers of two up to 2^MAX_P_ROOTS take squarings and square roots, the others pow
    rng = np.random.default_rng(int(p * 10))
    n = 4
    lim = cpg.JointLimits(-np.ones(n), np.ones(n), np.full(n, 0.8))
    motion = cpg.FourierMotion(rng.uniform(-0.2, 0.2, n), rng.normal(0, 0.05, (n, 3)), rng.normal(0, 0.05, (n, 3)), 10.0)
    osc = cpg.BoundedOscillator(lim, cpg.Gains(B=15, K=10, D=25, gamma=10, p=p), motion,
                                position=rng.uniform(-0.95, 0.95, n), velocity=rng.uniform(-0.7, 0.7, n))
    assert kernel.psi_exponent(osc._model_k) == p
    dx, V, status = reference.bounded_rhs(osc.state, osc._reference_model)
    assert status == osc.status == cpg.StepStatus.OK
    assert np.all(np.abs(osc._k - dx) <= 1e-12 * (1.0 + np.abs(dx)))
    assert osc.lyapunov == pytest.approx(V, rel=1e-12, abs=1e-15)


def test_solve_equals_numpy_and_a_singular_matrix_gives_nonfinite_not_an_exception():
    rng = np.random.default_rng(5)
    for N in (1, 3, 15):
        A = rng.normal(size=(N, N)) + N * np.eye(N)
        b = rng.normal(size=N)
        z, LU = b.copy(), A.copy()
        _solve(LU, z)
        np.testing.assert_allclose(z, np.linalg.solve(A, b), rtol=1e-12, atol=1e-14)
    z = np.ones(3)
    _solve(np.zeros((3, 3)), z)
    assert not np.all(np.isfinite(z))


def test_simulate_starts_numba_without_scipy_and_leaves_it_importable(tmp_path):
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({
        "oscillator": "bounded", "limits": {"lower": [-1.0], "upper": [1.0], "max_velocity": [2.0]},
        "gains": {"B": 15, "K": 10, "D": 25}, "duration": 0.5, "initial": {"position": [0.2]},
        "motions": {"m": {"type": "fourier", "period": 4.0, "offset": [0.1], "cos": [[0.3]], "sin": [[0.2]]}},
        "timeline": [{"t": 0, "motion": "m"}]}))
    code = (f"import sys; from icpg.cli import main; code = main(['simulate', {str(scenario)!r}, '-o', "
            f"{str(tmp_path / 'o.csv')!r}, '-q']); loaded = 'scipy' in sys.modules; "
            "import scipy.linalg; from numba.np import arraymath; "
            "print(code, loaded, arraymath._HAVE_BLAS, scipy.linalg.__name__)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["0", "False", "False", "scipy.linalg"]
    assert (tmp_path / "o.csv").read_text().count("\n") == 52   # a header, t = 0, 0.01, ..., 0.5 s
