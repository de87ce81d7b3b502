"""The compiled (numba) oscillator kernel: the same equations as `cpg.reference`, written as loops.

Layout of the packed arguments (built once per motion switch by `pack_params`). Slot 0 is the
active motion, slot 1 the motion a blended switch comes from (see `rhs`):
    params: shape (2, 6, n) rows = y_avg, d_y, d_v, B, K, D
    coef:   shape (2, n, 1 + 2M) = [offset | cos (M) | sin (M)], M >= each slot's harmonics
    scal:   shape (3, 5); rows 0, 1 = omega (rad/s), gamma, p (0 = exact psi), kind (0 bounded,
            1 unbounded), harmonics m; row 2 = the blend: active (0/1), weight w of slot 0,
            phase offset of slot 1 (s), elapsed (s), duration (s)
    trig:   shape (2, M) scratch for cos(k omega phi), sin(k omega phi)
Kernels use error_model="numpy": a division by zero gives inf (caught as NONFINITE), never raises.
State x (2n+1,) and its derivative k (2n+1,) travel together: RK4's last evaluation at the new
state is kept as the next step's first stage (first-same-as-last), and it gives the outputs
(ddy) at no extra cost. aux (3,) holds V, max |u| and the fast (stiff) rate at the current state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

OK, NONFINITE, PSI_DOMAIN = 0, 1, 2
STIFF = 3  # internal: RK4 declined the step (dt beyond its stability region); never returned to callers
BOUNDED, UNBOUNDED = 0, 1


def pack_params(model, kind: int, previous: tuple | None = None, blend_duration: float = 0.0,
                phase_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(params, coef, scal, trig) for the active `cpg.reference.Model`; with `previous` (the packed
    arrays in use so far) and blend_duration > 0, slot 1 holds the motion blended out of."""
    m = model.cos.shape[1]
    M = m
    if previous is not None and blend_duration > 0:
        M = max(m, int(previous[2][0, 4]))
    params = np.zeros((2, 6, model.offset.shape[0]))
    coef = np.zeros((2, model.offset.shape[0], 1 + 2 * M))
    scal = np.zeros((3, 5))
    params[0] = np.vstack([model.y_avg, model.d_y, model.d_v, model.B, model.K, model.D])
    coef[0, :, 0] = model.offset
    coef[0, :, 1:1 + m] = model.cos
    coef[0, :, 1 + M:1 + M + m] = model.sin
    scal[0] = [model.omega, model.gamma, model.p, kind, m]
    if previous is not None and blend_duration > 0:
        p_params, p_coef, p_scal, _ = previous
        pm = int(p_scal[0, 4])
        pM = (p_coef.shape[2] - 1) // 2
        params[1] = p_params[0]
        coef[1, :, 0] = p_coef[0, :, 0]
        coef[1, :, 1:1 + pm] = p_coef[0, :, 1:1 + pm]
        coef[1, :, 1 + M:1 + M + pm] = p_coef[0, :, 1 + pM:1 + pM + pm]
        scal[1] = p_scal[0]
        scal[2] = [1.0, 0.0, phase_offset, 0.0, blend_duration]
    return params, coef, scal, np.zeros((2, max(M, 1)))


@njit(cache=True, nogil=True, error_model="numpy")
def smoothstep(u):
    """0 -> 1 with zero first and second derivatives at both ends (C2): 10u^3 - 15u^4 + 6u^5."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@njit(cache=True, nogil=True, error_model="numpy")
def begin_step(scal, dt):
    """Set the blend weight for the coming step of dt (evaluated at its midpoint); returns True
    while a blend is active."""
    if scal[2, 0] == 0.0:
        return False
    scal[2, 1] = smoothstep((scal[2, 3] + 0.5 * dt) / scal[2, 4])
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def end_step(scal, dt):
    """Account a finished step of dt in the blend; ends the blend when it is complete."""
    if scal[2, 0] != 0.0:
        scal[2, 3] += dt
        if scal[2, 3] >= scal[2, 4]:
            scal[2, 0] = 0.0
            scal[2, 1] = 1.0


@njit(cache=True, nogil=True, error_model="numpy")
def _fill_trig(phi, omega, m, trig):
    # cos(k w phi), sin(k w phi) by the angle-addition recurrence: two libm calls per evaluation
    c1 = math.cos(omega * phi)
    s1 = math.sin(omega * phi)
    ck, sk = 1.0, 0.0
    for k in range(m):
        ck, sk = ck * c1 - sk * s1, sk * c1 + ck * s1
        trig[0, k] = ck
        trig[1, k] = sk


@njit(cache=True, nogil=True, error_model="numpy")
def _desired_joint(j, coef, trig, m, M, omega):
    f = coef[j, 0]
    f1 = 0.0
    f2 = 0.0
    for k in range(m):
        w = omega * (k + 1)
        ca = coef[j, 1 + k]
        sa = coef[j, 1 + M + k]
        c = trig[0, k]
        s = trig[1, k]
        f += ca * c + sa * s
        f1 += w * (sa * c - ca * s)
        f2 -= w * w * (ca * c + sa * s)
    return f, f1, f2


@njit(cache=True, nogil=True, error_model="numpy")
def _rhs_single(x, params, coef, scal, trig, out, aux):
    """dx/dt of one motion (one slot of the packed arrays); see `rhs`."""
    n = params.shape[1]
    M = (coef.shape[1] - 1) // 2
    omega, gamma, p, kind, m = scal[0], scal[1], scal[2], scal[3], int(scal[4])
    phi = x[2 * n]
    _fill_trig(phi, omega, m, trig)
    V = 0.0
    W = 0.0
    umax = 0.0
    fast = 0.0
    if kind == UNBOUNDED:
        for j in range(n):
            f, f1, f2 = _desired_joint(j, coef, trig, m, M, omega)
            B = params[3, j]
            K = params[4, j]
            e_s = x[j] - f
            e_ds = x[n + j] - f1
            out[j] = x[n + j]
            out[n + j] = f2 - B * e_ds - K * e_s
            W += e_s * K * f1 + e_ds * f2
            V += 0.5 * (K * e_s * e_s + e_ds * e_ds)
    else:
        for j in range(n):
            f, f1, f2 = _desired_joint(j, coef, trig, m, M, omega)
            y_avg = params[0, j]
            d_y = params[1, j]
            d_v = params[2, j]
            B = params[3, j]
            K = params[4, j]
            D = params[5, j]
            a = (f - y_avg) / d_y
            b = f1 / d_v
            g_p = math.atanh(a) if abs(a) < 1.0 else math.copysign(math.inf, a)
            J_gp = d_y * (1.0 - a * a)
            s1 = x[j]
            s2 = x[n + j]
            t1 = math.tanh(s1)
            t2 = math.tanh(s2)
            ch = math.cosh(s1)
            J_s1 = d_y / (ch * ch)
            u = J_s1 / J_gp * b
            if abs(u) > umax:
                umax = abs(u)
            if p == 0.0:
                sat_u = u
                dsat = 1.0
            else:
                q = 1.0 + abs(u) ** p
                sat_u = u * q ** (-1.0 / p)
                dsat = q ** (-1.0 / p - 1.0)
            if abs(sat_u) < 1.0:
                psi = math.atanh(sat_u)
            else:
                psi = math.copysign(math.inf, sat_u)
            J_psi = d_v * (1.0 - sat_u * sat_u)
            e1 = s1 - g_p
            e2 = s2 - psi
            dg_p = f1 / J_gp
            psi_phi = dsat * J_s1 / (J_psi * J_gp) * (f2 + 2.0 * d_v * d_v * a * b * b / J_gp)
            psi_t = -2.0 * dsat * d_v * d_v * t1 * t2 * b / (J_psi * J_gp)
            W += (D * e1 + B * e2) * dg_p + (B * e1 + K * e2) * psi_phi
            if D / B * d_v / J_s1 > fast:
                fast = D / B * d_v / J_s1
            out[j] = d_v * t2 / J_s1
            out[n + j] = psi_phi + psi_t - B * e1 - K * e2 - D / B * d_v / J_s1 * (t2 - sat_u)
            V += 0.5 * (D * e1 * e1 + 2.0 * B * e1 * e2 + K * e2 * e2)
    out[2 * n] = 1.0 + gamma * W
    aux[0] = V
    aux[1] = umax
    aux[2] = fast
    if kind == BOUNDED and p == 0.0 and umax >= 1.0:
        return PSI_DOMAIN
    for i in range(2 * n + 1):
        if not math.isfinite(out[i]):
            return NONFINITE
    if not math.isfinite(V):
        return NONFINITE
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
def rhs(x, params, coef, scal, trig, out, aux):
    """dx/dt into `out`, V into aux[0], max |u| into aux[1], the fast rate into aux[2]; returns a status.

    The fast rate (1/s) is max_j (D_j / B_j) d_v,j / J_s1,j: the damping of s2 near a position limit,
    the stiff mode that explicit RK4 can only follow while dt times it stays below ~2.8.

    During a blended switch (scal[2, 0] = 1) the right-hand side is w f_new + (1 - w) f_old, both
    evaluated at the same shape state (the old motion at phase phi + its offset), with w rising
    smoothly from 0 to 1: the acceleration reference ddy then changes continuously instead of
    jumping at the switch. V, the psi status and the convergence theory are those of the new motion.
    """
    st = _rhs_single(x, params[0], coef[0], scal[0], trig, out, aux)
    if st != OK or scal[2, 0] == 0.0:
        return st
    N = x.shape[0]
    w = scal[2, 1]
    xo = x.copy()
    xo[N - 1] += scal[2, 2]
    out_old = np.empty(N)
    aux_old = np.empty(3)
    st = _rhs_single(xo, params[1], coef[1], scal[1], trig, out_old, aux_old)
    if st != OK:
        return st
    for i in range(N):
        out[i] = w * out[i] + (1.0 - w) * out_old[i]
    if aux_old[2] > aux[2]:
        aux[2] = aux_old[2]
    return OK


#: Stiff fallback: no state component may change by more than this per sub-step.
MAX_SUBSTEP_CHANGE = 0.05
#: Explicit RK4 is used while dt * (fast rate) stays below this (its real-axis stability bound is 2.78).
RK4_STABLE = 2.0


@njit(cache=True, nogil=True, error_model="numpy")
def _accept(x, k, aux, xs, kn, aux_new, params, coef, scal, trig):
    """Evaluate rhs at the candidate xs; if it is OK, make xs the state (and its derivative k)."""
    st = rhs(xs, params, coef, scal, trig, kn, aux_new)
    if st != OK:
        return st
    for i in range(x.shape[0]):
        x[i] = xs[i]
        k[i] = kn[i]
    for i in range(3):
        aux[i] = aux_new[i]
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
def rk4_step(x, k, aux, dt, params, coef, scal, trig, work, check_stiff=False):
    """Advance x by one RK4 step of dt, in place. k must hold rhs(x) on entry and holds rhs(x_new)
    on return. work: shape (5, 2n+1) scratch. On a non-OK status x, k, aux are left unchanged.
    With check_stiff, a step beyond RK4's stability region returns STIFF instead."""
    N = x.shape[0]
    xs = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    kn = work[4]
    aux_new = np.empty(3)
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


@njit(cache=True, nogil=True, error_model="numpy")
def implicit_euler_step(x, k, aux, h, params, coef, scal, trig, work, jac):
    """One linearly implicit (Rosenbrock) Euler step: solve (I - h J) dx = h f(x), J by differences.

    L-stable, so the fast mode of a near-limit state (eigenvalue ~ -(D/B) d_v / J_s1, up to 1e10/s)
    does not limit h. On success x, k (= f(x_new)) and aux are updated; otherwise left unchanged.
    """
    N = x.shape[0]
    xs = work[0]
    fc = work[1]
    kn = work[4]
    aux_new = np.empty(3)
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
    for i in range(N * N):
        if not math.isfinite(jac.ravel()[i]):
            return NONFINITE
    dx = np.linalg.solve(jac, h * k)
    for i in range(N):
        xs[i] = x[i] + dx[i]
        if not math.isfinite(xs[i]):
            return NONFINITE
    return _accept(x, k, aux, xs, kn, aux_new, params, coef, scal, trig)


@njit(cache=True, nogil=True, error_model="numpy")
def robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac):
    """One step of dt that survives stiff moments.

    Near a position limit J_s1 -> 0 and ds1, ds2 scale like 1/J_s1 (math.md section 5): from 1e-9 rad
    off a limit, moving towards it, s2 has a mode with a time constant below a nanosecond while the
    motion itself stays O(1); with many harmonics and gamma >> 1 the phase equation can be as stiff.
    When the plain RK4 step fails, is beyond RK4's stability region (detected from its stages), or
    would move the highest harmonic's angle by more than MAX_HARMONIC_ADVANCE (the phase running
    fast in an AOS transient: accuracy, not stability), dt
    is covered by sub-steps sized so that no state component moves by more than MAX_SUBSTEP_CHANGE,
    each by RK4 at the largest stable fraction of it (down to dt * MIN_RK4_FRACTION) and by implicit
    Euler only where even that is unstable. The same happens, without
    trying RK4 first, whenever dt times the fast rate (aux[2]) is beyond RK4's stability region. backup: (3, 2n+1) and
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


@njit(cache=True, nogil=True, error_model="numpy")
def _robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac):
    N = x.shape[0]
    # the highest harmonic's angular rate (rad/s of phase) of the motions in use
    wmax = scal[0, 0] * scal[0, 4]
    if scal[2, 0] != 0.0 and scal[1, 0] * scal[1, 4] > wmax:
        wmax = scal[1, 0] * scal[1, 4]
    if aux[2] * dt < RK4_STABLE and wmax * abs(k[N - 1]) * dt < MAX_HARMONIC_ADVANCE:
        st = rk4_step(x, k, aux, dt, params, coef, scal, trig, work, True)
        if st != NONFINITE and st != STIFF:
            return st
    for i in range(N):
        backup[0, i] = x[i]
        backup[1, i] = k[i]
    backup[2, 0] = aux[0]
    backup[2, 1] = aux[1]
    backup[2, 2] = aux[2]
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
        if aux[2] * min(h, dt * MIN_RK4_FRACTION) < RK4_STABLE:   # else no RK4 fraction can be stable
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
            x[i] = backup[0, i]
            k[i] = backup[1, i]
        aux[0] = backup[2, 0]
        aux[1] = backup[2, 1]
        aux[2] = backup[2, 2]
        return st if st != OK else NONFINITE
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
def outputs(x, k, aux, params, scal, out):
    """Fill out (3n+1,) = [y (n), dy (n), ddy (n), V] from the state and its derivative."""
    n = params.shape[2]
    if scal[0, 3] == UNBOUNDED:
        for j in range(n):
            out[j] = x[j]
            out[n + j] = x[n + j]
            out[2 * n + j] = k[n + j]
    else:
        for j in range(n):
            t1 = math.tanh(x[j])
            t2 = math.tanh(x[n + j])
            out[j] = params[0, 0, j] + params[0, 1, j] * t1
            out[n + j] = params[0, 2, j] * t2
            out[2 * n + j] = params[0, 2, j] * (1.0 - t2 * t2) * k[n + j]
    out[3 * n] = aux[0]


@njit(cache=True, nogil=True, error_model="numpy")
def advance(x, k, aux, dt, steps, params, coef, scal, trig, work, sample_every, first_step, samples, row0):
    """Run up to `steps` RK4 steps. After a step whose global index (first_step + i + 1) is a
    multiple of sample_every, write a row [phase, y, dy, ddy, V] into samples[row], row from row0.
    Returns (steps done, rows written, status); stops at the first non-OK status."""
    row = row0
    out = np.empty(samples.shape[1] - 1) if samples.shape[0] > 0 else np.empty(0)
    n = params.shape[2]
    backup = np.empty((3, x.shape[0]))
    jac = np.empty((x.shape[0], x.shape[0]))
    for i in range(steps):
        st = robust_step(x, k, aux, dt, params, coef, scal, trig, work, backup, jac)
        if st != OK:
            return i, row - row0, st
        if sample_every > 0 and (first_step + i + 1) % sample_every == 0 and row < samples.shape[0]:
            outputs(x, k, aux, params, scal, out)
            samples[row, 0] = x[2 * n]
            for c in range(out.shape[0]):
                samples[row, 1 + c] = out[c]
            row += 1
    return steps, row - row0, OK


@njit(cache=True, nogil=True, error_model="numpy")
def step_batch(X, Kd, A, dt, params, coef, scal, trig, work, status):
    """One step for each of N oscillators sharing one motion and gains: X, Kd (N, 2n+1), A (N, 3).
    (No blended switches in a batch: the blend clock would advance once per oscillator.)"""
    backup = np.empty((3, X.shape[1]))
    jac = np.empty((X.shape[1], X.shape[1]))
    for i in range(X.shape[0]):
        status[i] = robust_step(X[i], Kd[i], A[i], dt, params, coef, scal, trig, work, backup, jac)
