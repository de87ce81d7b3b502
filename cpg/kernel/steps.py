"""The compiled step: the blend clock, classic RK4 (with stiffness detection), the linearly implicit
Euler fallback, and `robust_step`, which picks between them so a step of dt survives stiff moments.
"""

from __future__ import annotations

import math

from numba import njit

from cpg.kernel.equations import rhs
from cpg.kernel.layout import (A_FAST, ACTIVE, AUX_SIZE, B_ACTIVE, B_DURATION, B_ELAPSED, B_WEIGHT, BK_AUX,
                               BK_K, BK_X, BLEND, KERNEL_JIT, PREVIOUS, S_HARMONICS, S_OMEGA, STIFF, W_AUX,
                               W_K2, W_K3, W_K4, W_KN, W_XS)
from cpg.status import NONFINITE, OK, PSI_DOMAIN


@njit(**KERNEL_JIT)
def smoothstep(u):
    """0 -> 1 with zero first and second derivatives at both ends (C2): 10u^3 - 15u^4 + 6u^5."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@njit(**KERNEL_JIT)
def begin_step(scal, dt):
    """Set the blend weight for the coming step of dt (evaluated at its midpoint); returns True
    while a blend is active."""
    if scal[BLEND, B_ACTIVE] == 0.0:
        return False
    scal[BLEND, B_WEIGHT] = smoothstep((scal[BLEND, B_ELAPSED] + 0.5 * dt) / scal[BLEND, B_DURATION])
    return True


@njit(**KERNEL_JIT)
def end_step(scal, dt):
    """Account a finished step of dt in the blend; ends the blend when it is complete."""
    if scal[BLEND, B_ACTIVE] != 0.0:
        scal[BLEND, B_ELAPSED] += dt
        if scal[BLEND, B_ELAPSED] >= scal[BLEND, B_DURATION]:
            scal[BLEND, B_ACTIVE] = 0.0
            scal[BLEND, B_WEIGHT] = 1.0



#: Stiff fallback: no state component may change by more than this per sub-step.
MAX_SUBSTEP_CHANGE = 0.05
#: Explicit RK4 is used while dt * (fast rate) stays below this (its real-axis stability bound is 2.78).
RK4_STABLE = 2.0


@njit(**KERNEL_JIT)
def _accept(x, k, aux, xs, kn, aux_new, params, coef, scal, trig):
    """Evaluate rhs at the candidate xs; if it is OK, make xs the state (and its derivative k)."""
    st = rhs(xs, params, coef, scal, trig, kn, aux_new)
    if st != OK:
        return st
    for i in range(x.shape[0]):
        x[i] = xs[i]
        k[i] = kn[i]
    for i in range(AUX_SIZE):
        aux[i] = aux_new[i]
    return OK


@njit(**KERNEL_JIT)
def rk4_step(x, k, aux, dt, params, coef, scal, trig, work, check_stiff=False):
    """Advance x by one RK4 step of dt, in place. k must hold rhs(x) on entry and holds rhs(x_new)
    on return. work: (WORK_ROWS, 2n+1) scratch. On a non-OK status x, k, aux are left unchanged.
    With check_stiff, a step beyond RK4's stability region returns STIFF instead."""
    N = x.shape[0]
    xs = work[W_XS]
    k2 = work[W_K2]
    k3 = work[W_K3]
    k4 = work[W_K4]
    kn = work[W_KN]
    aux_new = work[W_AUX]     # rows of work, not fresh arrays: a step allocates nothing
    for i in range(N):
        if not math.isfinite(k[i]):
            # the cached derivative is bad (the state is stuck): re-evaluate to report why
            st = rhs(x, params, coef, scal, trig, kn, aux_new)
            if st != OK:
                return st
            for q in range(N):
                k[q] = kn[q]
            break
    for i in range(N):
        xs[i] = x[i] + 0.5 * dt * k[i]
    st = rhs(xs, params, coef, scal, trig, k2, aux_new)
    if st != OK:
        return st
    for i in range(N):
        xs[i] = x[i] + 0.5 * dt * k2[i]
    st = rhs(xs, params, coef, scal, trig, k3, aux_new)
    if st != OK:
        return st
    if check_stiff:
        # Stiffness detection from the stages (as in Hairer & Wanner's DOPRI5): for x' = lambda x,
        # 2 |k3 - k2| / |k2 - k1| = |dt lambda| exactly. Beyond RK4's stability region the step would
        # be garbage that can look fine (e.g. a phase that freezes), so decline it.
        num = 0.0
        den = 0.0
        scale = 0.0
        for i in range(N):
            num += (k3[i] - k2[i]) ** 2
            den += (k2[i] - k[i]) ** 2
            scale += k[i] * k[i]
        if den > 1e-20 * (1.0 + scale) and 4.0 * num > RK4_STABLE * RK4_STABLE * den:
            return STIFF
    for i in range(N):
        xs[i] = x[i] + dt * k3[i]
    st = rhs(xs, params, coef, scal, trig, k4, aux_new)
    if st != OK:
        return st
    for i in range(N):
        xs[i] = x[i] + dt / 6.0 * (k[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not math.isfinite(xs[i]):
            return NONFINITE
    return _accept(x, k, aux, xs, kn, aux_new, params, coef, scal, trig)


#: Most a step may advance the highest harmonic's angle (rad). At 1 ms a 60-harmonic, 2 s gait moves
#: it 0.19 rad per step; in an AOS transient the phase can run hundreds of times faster than t.
MAX_HARMONIC_ADVANCE = 0.3
#: Smallest RK4 sub-step tried (as a fraction of dt) before the implicit fallback.
MIN_RK4_FRACTION = 1.0 / 64.0
#: Give up (and keep the state) after this many sub-steps within one step.
MAX_SUBSTEPS = 4000


@njit(**KERNEL_JIT)
def implicit_euler_step(x, k, aux, h, params, coef, scal, trig, work, jac):
    """One linearly implicit (Rosenbrock) Euler step: solve (I - h J) dx = h f(x), J by differences.

    L-stable, so the fast mode of a near-limit state (eigenvalue ~ -(D/B) d_v / J_s1, up to 1e10/s)
    does not limit h. On success x, k (= f(x_new)) and aux are updated; otherwise left unchanged.
    """
    N = x.shape[0]
    xs = work[W_XS]
    fc = work[W_K2]
    kn = work[W_KN]
    aux_new = work[W_AUX]
    for c in range(N):
        for i in range(N):
            xs[i] = x[i]
        delta = 1e-7 * max(1.0, abs(x[c]))
        xs[c] = x[c] + delta
        st = rhs(xs, params, coef, scal, trig, fc, aux_new)
        if st == PSI_DOMAIN:
            return st
        for i in range(N):
            jac[i, c] = -h * (fc[i] - k[i]) / delta
        jac[c, c] += 1.0
    for i in range(N):
        for c in range(N):
            if not math.isfinite(jac[i, c]):
                return NONFINITE
    dx = work[W_K3]
    for i in range(N):
        dx[i] = h * k[i]
    _solve(jac, dx)
    for i in range(N):
        xs[i] = x[i] + dx[i]
        if not math.isfinite(xs[i]):
            return NONFINITE
    return _accept(x, k, aux, xs, kn, aux_new, params, coef, scal, trig)


@njit(**KERNEL_JIT)
def _solve(A, b):
    """Solve A z = b in place (A (N, N) is overwritten by its LU factors, b (N,) by z): Gaussian
    elimination with partial pivoting, as LAPACK's dgesv, written out so the kernel needs no LAPACK
    (numba's linear algebra needs scipy at start-up; see cpg.cli). A singular A gives inf/nan in z
    (caught as NONFINITE by the caller), never an exception."""
    N = b.shape[0]
    for c in range(N):
        piv = c
        for i in range(c + 1, N):
            if abs(A[i, c]) > abs(A[piv, c]):
                piv = i
        if piv != c:
            for q in range(N):
                A[c, q], A[piv, q] = A[piv, q], A[c, q]
            b[c], b[piv] = b[piv], b[c]
        inv = 1.0 / A[c, c]
        for i in range(c + 1, N):
            l = A[i, c] * inv
            if l != 0.0:
                for q in range(c + 1, N):
                    A[i, q] -= l * A[c, q]
                b[i] -= l * b[c]
    for c in range(N - 1, -1, -1):
        z = b[c]
        for q in range(c + 1, N):
            z -= A[c, q] * b[q]
        b[c] = z / A[c, c]


@njit(**KERNEL_JIT)
def robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac):
    """One step of dt that survives stiff moments.

    Near a position limit J_s1 -> 0 and ds1, ds2 scale like 1/J_s1 (docs/math.md, "What holds in discrete time"): from 1e-9 rad
    off a limit, moving towards it, s2 has a mode with a time constant below a nanosecond while the
    motion itself stays O(1); with many harmonics and gamma >> 1 the phase equation can be as stiff.
    When the plain RK4 step fails, is beyond RK4's stability region (detected from its stages), or
    would move the highest harmonic's angle by more than MAX_HARMONIC_ADVANCE (the phase running
    fast in an AOS transient: accuracy, not stability), dt
    is covered by sub-steps sized so that no state component moves by more than MAX_SUBSTEP_CHANGE,
    each by RK4 at the largest stable fraction of it (down to dt * MIN_RK4_FRACTION) and by implicit
    Euler only where even that is unstable. The same happens, without
    trying RK4 first, whenever dt times the fast rate (aux[A_FAST]) is beyond RK4's stability region. backup: (BACKUP_ROWS, 2n+1) and
    jac: (2n+1, 2n+1) scratch. Returns a status; on failure x, k, aux are as before the call.
    """
    blending = begin_step(scal, dt)
    if blending:
        # k was evaluated with the previous step's weight: re-evaluate it with this step's
        st = rhs(x, params, coef, scal, trig, k, aux)
        if st != OK:
            return st
    st = _robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac)
    if st == OK and blending:
        end_step(scal, dt)
    return st


@njit(**KERNEL_JIT)
def _robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac):
    N = x.shape[0]
    # the highest harmonic's angular rate (rad/s of phase) of the motions in use
    wmax = scal[ACTIVE, S_OMEGA] * scal[ACTIVE, S_HARMONICS]
    if scal[BLEND, B_ACTIVE] != 0.0 and scal[PREVIOUS, S_OMEGA] * scal[PREVIOUS, S_HARMONICS] > wmax:
        wmax = scal[PREVIOUS, S_OMEGA] * scal[PREVIOUS, S_HARMONICS]
    if aux[A_FAST] * dt < RK4_STABLE and wmax * abs(k[N - 1]) * dt < MAX_HARMONIC_ADVANCE:
        st = rk4_step(x, k, aux, dt, params, coef, scal, trig, work, True)
        if st != NONFINITE and st != STIFF:
            return st
    for i in range(N):
        backup[BK_X, i] = x[i]
        backup[BK_K, i] = k[i]
    for i in range(AUX_SIZE):
        backup[BK_AUX, i] = aux[i]
    remaining = dt
    count = 0
    shrink = 1.0
    while remaining > 1e-12 * dt and count < MAX_SUBSTEPS:
        kmax = 0.0
        for i in range(N):
            if abs(k[i]) > kmax:
                kmax = abs(k[i])
        h = remaining
        if kmax * h > MAX_SUBSTEP_CHANGE * shrink:
            h = MAX_SUBSTEP_CHANGE * shrink / kmax
        if wmax * abs(k[N - 1]) * h > MAX_HARMONIC_ADVANCE * shrink:
            h = MAX_HARMONIC_ADVANCE * shrink / (wmax * abs(k[N - 1]))
        # RK4 (4th order) at h, or at h/2, h/4, ... down to dt/64 where that is stable; only a mode
        # faster than that (~1e5/s at 1 ms, e.g. next to a position limit) takes implicit Euler
        st = STIFF
        h_rk = h
        if aux[A_FAST] * min(h, dt * MIN_RK4_FRACTION) < RK4_STABLE:   # else no RK4 fraction can be stable
            st = rk4_step(x, k, aux, h_rk, params, coef, scal, trig, work, True)
            while (st == STIFF or st == NONFINITE) and h_rk > dt * MIN_RK4_FRACTION:
                h_rk *= 0.5
                st = rk4_step(x, k, aux, h_rk, params, coef, scal, trig, work, True)
        if st == STIFF or st == NONFINITE:
            st = implicit_euler_step(x, k, aux, h, params, coef, scal, trig, work, jac)
        else:
            h = h_rk
        count += 1
        if st == OK:
            remaining -= h
            shrink = min(1.0, shrink * 4.0)
        elif st == NONFINITE and shrink > 1e-6:
            shrink *= 0.125
        else:
            break
    if remaining > 1e-12 * dt:
        for i in range(N):
            x[i] = backup[BK_X, i]
            k[i] = backup[BK_K, i]
        for i in range(AUX_SIZE):
            aux[i] = backup[BK_AUX, i]
        return st if st != OK else NONFINITE
    return OK
