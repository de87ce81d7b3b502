"""The compiled loops: the outputs of a state, `advance` (many steps of one oscillator, sampled)
and `step_batch` (one step of many oscillators sharing one motion).
"""

from __future__ import annotations

import math

from numba import njit

from cpg.kernel.layout import A_V, ACTIVE, KERNEL_JIT, P_D_V, P_D_Y, P_Y_AVG, S_KIND, UNBOUNDED
from cpg.kernel.steps import robust_step
from cpg.status import OK


@njit(**KERNEL_JIT)
def outputs(x, k, aux, params, scal, out):
    """Fill out (3n+1,) = [y (n), dy (n), ddy (n), V] from the state and its derivative."""
    n = params.shape[2]
    if scal[ACTIVE, S_KIND] == UNBOUNDED:
        for j in range(n):
            out[j] = x[j]
            out[n + j] = x[n + j]
            out[2 * n + j] = k[n + j]
    else:
        for j in range(n):
            t1 = math.tanh(x[j])
            t2 = math.tanh(x[n + j])
            out[j] = params[ACTIVE, P_Y_AVG, j] + params[ACTIVE, P_D_Y, j] * t1
            out[n + j] = params[ACTIVE, P_D_V, j] * t2
            out[2 * n + j] = params[ACTIVE, P_D_V, j] * (1.0 - t2 * t2) * k[n + j]
    out[3 * n] = aux[A_V]


@njit(**KERNEL_JIT)
def advance(x, k, aux, dt, steps, params, coef, scal, trig, work, backup, jac, sample_every, first_step,
            samples, row0):
    """Run up to `steps` RK4 steps. After a step whose global index (first_step + i + 1) is a
    multiple of sample_every, write a row [phase, y, dy, ddy, V] into samples[row], row from row0.
    Returns (steps done, rows written, status); stops at the first non-OK status."""
    row = row0
    n = params.shape[2]
    for i in range(steps):
        st = robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac)
        if st != OK:
            return i, row - row0, st
        if sample_every > 0 and (first_step + i + 1) % sample_every == 0 and row < samples.shape[0]:
            samples[row, 0] = x[2 * n]
            outputs(x, k, aux, params, scal, samples[row, 1:])
            row += 1
    return steps, row - row0, OK


@njit(**KERNEL_JIT)
def step_batch(X, Kd, A, dt, params, coef, scal, trig, work, backup, jac, status):
    """One step for each of N oscillators sharing one motion and gains: X, Kd (N, 2n+1), A (N, AUX_SIZE).
    (No blended switches in a batch: the blend clock would advance once per oscillator.)"""
    for i in range(X.shape[0]):
        status[i] = robust_step(X[i], Kd[i], A[i], dt, params, coef, scal, trig, work, backup, jac)
