"""The compiled right-hand side: dx/dt of one motion (`_rhs_single`) and of a blended switch (`rhs`).

The same equations as `cpg.reference`, written as loops over the joints; argument layout in
`cpg.kernel`. Written for speed (a step is four evaluations): per joint two `exp` and two `log`
calls (tanh and sech^2 of s1 from one exp, tanh s2 from another, atanh of a and of sat(u) as
logs of a ratio), the saturation by squarings and square roots when p is a power of two, the
constants that depend on the limits and gains alone packed once per switch (`layout.pack`),
and no array temporaries. Each rewritten function agrees with the reference's to a few units
in the last place (absolute, on the O(1) state), checked by tests/test_cpg_kernel.py.
"""

from __future__ import annotations

import math

from numba import njit

from cpg.kernel.layout import (A_FAST, A_U_MAX, A_V, ACTIVE, B_ACTIVE, B_PHASE_OFFSET, B_WEIGHT, BLEND,
                               BOUNDED, C_COS, C_OFFSET, KERNEL_JIT, P_2DV2_DY, P_2DV_DY, P_B, P_D, P_D_V, P_D_Y, P_FAST,
                               P_INV_DV, P_INV_DY, P_K, P_Y_AVG, PREVIOUS, R_A, R_B, R_DSAT, R_E1, R_E2, R_F,
                               R_F1, R_F2, R_G_P, R_INV_GP, R_PSI, R_SAT, R_SECH2, R_T1, R_T2, S_GAMMA,
                               S_HARMONICS, S_KIND, S_OMEGA, S_P, S_P_ROOTS, TRIG_AUX, TRIG_COS, TRIG_K,
                               TRIG_SIN, UNBOUNDED)
from cpg.status import NONFINITE, OK, PSI_DOMAIN


@njit(**KERNEL_JIT, inline="always")
def _log_atanh(z, ratio):
    """atanh z given ratio = (1 + z) / (1 - z): log(ratio) / 2, one log (half the cost of libm's
    atanh); 1 - z and 1 + z are exact where they cancel (Sterbenz), so the error is a few ulp,
    absolute. +-inf for |z| >= 1 (as the reference's arctanh)."""
    if abs(z) < 1.0:
        return 0.5 * math.log(ratio)
    return math.copysign(math.inf, z)


@njit(**KERNEL_JIT)
def _desired(phi, slot, coef, scal, T, n):
    """f, f', f'' of every joint at phase phi into rows R_F, R_F1, R_F2 of T (the trig table)."""
    omega, m = scal[slot, S_OMEGA], int(scal[slot, S_HARMONICS])
    M = (coef.shape[1] - 1) // 2
    for j in range(n):
        T[R_F, j] = coef[slot, C_OFFSET, j]
        T[R_F1, j] = 0.0
        T[R_F2, j] = 0.0
    # cos(k w phi), sin(k w phi) by the angle-addition recurrence: two libm calls per evaluation
    c1 = math.cos(omega * phi)
    s1 = math.sin(omega * phi)
    c, s = 1.0, 0.0
    for k in range(m):
        c, s = c * c1 - s * s1, s * c1 + c * s1
        T[TRIG_COS, k] = c
        T[TRIG_SIN, k] = s
        w = omega * (k + 1)
        w2 = w * w
        for j in range(n):   # harmonic k of every joint: independent, so one vector loop (coef rows)
            ca = coef[slot, C_COS + k, j]
            sa = coef[slot, C_COS + M + k, j]
            g = ca * c + sa * s     # shared by the series and its second derivative
            T[R_F, j] += g
            T[R_F1, j] += w * (sa * c - ca * s)
            T[R_F2, j] -= w2 * g


@njit(**KERNEL_JIT)
def _rhs_single(x, phase_offset, slot, params, coef, scal, T, out, aux):
    """dx/dt of the motion in `slot` (ACTIVE or PREVIOUS) seen at phase x[-1] + phase_offset; see `rhs`.

    The bounded case runs in passes over the joints, each storing its per-joint results in rows of
    T: the joints are independent, so within a pass the libm calls and divisions of different
    joints overlap instead of waiting on one joint's chain (log after division after exp).
    """
    n = params.shape[2]
    gamma, p, kind = scal[slot, S_GAMMA], scal[slot, S_P], scal[slot, S_KIND]
    roots = int(scal[slot, S_P_ROOTS])
    _desired(x[2 * n] + phase_offset, slot, coef, scal, T, n)
    V = 0.0
    W = 0.0
    umax = 0.0
    fast = 0.0
    if kind == UNBOUNDED:
        for j in range(n):
            f, f1, f2 = T[R_F, j], T[R_F1, j], T[R_F2, j]
            B = params[slot, P_B, j]
            K = params[slot, P_K, j]
            e_s = x[j] - f
            e_ds = x[n + j] - f1
            out[j] = x[n + j]
            out[n + j] = f2 - B * e_ds - K * e_s
            W += e_s * K * f1 + e_ds * f2
            V += 0.5 * (K * e_s * e_s + e_ds * e_ds)
    else:
        for j in range(n):
            a = (T[R_F, j] - params[slot, P_Y_AVG, j]) * params[slot, P_INV_DY, j]
            T[R_A, j] = a
            T[R_B, j] = T[R_F1, j] * params[slot, P_INV_DV, j]
            T[R_INV_GP, j] = 1.0 / (1.0 - a * a)                 # d_y / J_gp
            T[R_G_P, j] = (1.0 + a) / (1.0 - a)
        for j in range(n):
            # g_p = atanh a; tanh s and sech^2 s = 1 - tanh^2 s of s1 and s2 from e = exp(-2|s|)
            T[R_G_P, j] = _log_atanh(T[R_A, j], T[R_G_P, j])
            T[R_E1, j] = math.exp(-2.0 * abs(x[j]))
            T[R_E2, j] = math.exp(-2.0 * abs(x[n + j]))
        for j in range(n):
            e = T[R_E1, j]
            r = 1.0 / (1.0 + e)
            T[R_T1, j] = math.copysign((1.0 - e) * r, x[j])
            sech2 = 4.0 * e * r * r                              # J_s1 / d_y, no cancellation
            T[R_SECH2, j] = sech2
            e = T[R_E2, j]
            T[R_T2, j] = math.copysign((1.0 - e) / (1.0 + e), x[n + j])
            u = sech2 * T[R_INV_GP, j] * T[R_B, j]               # J_s1 / J_gp * b
            if abs(u) > umax:
                umax = abs(u)
            if p == 0.0:
                sat_u = u
                dsat = 1.0
            elif roots >= 0:
                # p = 2^roots: |u|^p by squarings, q^(1/p) by square roots (no pow calls)
                up = abs(u)
                for _ in range(roots):
                    up *= up
                q = 1.0 + up
                root = q
                for _ in range(roots):
                    root = math.sqrt(root)
                dsat = 1.0 / (root * q)                          # q^(-1/p - 1)
                sat_u = u * (q * dsat)
            else:
                q = 1.0 + abs(u) ** p
                r = q ** (-1.0 / p)
                sat_u = u * r
                dsat = r / q
            T[R_SAT, j] = sat_u
            T[R_DSAT, j] = dsat
            T[R_PSI, j] = (1.0 + sat_u) / (1.0 - sat_u)
        for j in range(n):
            T[R_PSI, j] = _log_atanh(T[R_SAT, j], T[R_PSI, j])
        for j in range(n):
            B = params[slot, P_B, j]
            K = params[slot, P_K, j]
            D = params[slot, P_D, j]
            a, b, inv_gp = T[R_A, j], T[R_B, j], T[R_INV_GP, j]
            sech2, sat_u, dsat, t2 = T[R_SECH2, j], T[R_SAT, j], T[R_DSAT, j], T[R_T2, j]
            inv_psi = 1.0 / (1.0 - sat_u * sat_u)                # d_v / J_psi
            inv_s1 = 1.0 / (params[slot, P_D_Y, j] * sech2)      # 1 / J_s1
            e1 = x[j] - T[R_G_P, j]
            e2 = x[n + j] - T[R_PSI, j]
            dg_p = T[R_F1, j] * params[slot, P_INV_DY, j] * inv_gp
            psi_phi = (dsat * sech2 * inv_gp * inv_psi * params[slot, P_INV_DV, j]
                       * (T[R_F2, j] + params[slot, P_2DV2_DY, j] * a * b * b * inv_gp))
            psi_t = -params[slot, P_2DV_DY, j] * dsat * T[R_T1, j] * t2 * b * inv_psi * inv_gp
            W += (D * e1 + B * e2) * dg_p + (B * e1 + K * e2) * psi_phi
            fast_j = params[slot, P_FAST, j] * inv_s1            # (D / B) d_v / J_s1
            if fast_j > fast:
                fast = fast_j
            out[j] = params[slot, P_D_V, j] * t2 * inv_s1
            out[n + j] = psi_phi + psi_t - B * e1 - K * e2 - fast_j * (t2 - sat_u)
            V += 0.5 * (D * e1 * e1 + 2.0 * B * e1 * e2 + K * e2 * e2)
    out[2 * n] = 1.0 + gamma * W
    aux[A_V] = V
    aux[A_U_MAX] = umax
    aux[A_FAST] = fast
    if kind == BOUNDED and p == 0.0 and umax >= 1.0:
        return PSI_DOMAIN
    for i in range(2 * n + 1):
        if not math.isfinite(out[i]):
            return NONFINITE
    if not math.isfinite(V):
        return NONFINITE
    return OK


@njit(**KERNEL_JIT)
def rhs(x, params, coef, scal, trig, out, aux):
    """dx/dt into `out`, V, max |u| and the fast rate into aux (A_V, A_U_MAX, A_FAST); returns a status.

    x, out: (2n+1,); trig: the Data's trig table (TRIG_ROWS, ...), also the blend's scratch.
    The fast rate (1/s) is max_j (D_j / B_j) d_v,j / J_s1,j: the damping of s2 near a position limit,
    the stiff mode that explicit RK4 can only follow while dt times it stays below ~2.8.

    During a blended switch (scal[BLEND, B_ACTIVE] = 1) the right-hand side is w f_new + (1 - w) f_old, both
    evaluated at the same shape state (the old motion at phase phi + its offset), with w rising
    smoothly from 0 to 1: the acceleration reference ddy then changes continuously instead of
    jumping at the switch. V, the psi status and the convergence theory are those of the new motion.
    """
    st = _rhs_single(x, 0.0, ACTIVE, params, coef, scal, trig, out, aux)
    if st != OK or scal[BLEND, B_ACTIVE] == 0.0:
        return st
    N = x.shape[0]
    w = scal[BLEND, B_WEIGHT]
    out_old = trig[TRIG_K]
    aux_old = trig[TRIG_AUX]
    st = _rhs_single(x, scal[BLEND, B_PHASE_OFFSET], PREVIOUS, params, coef, scal, trig, out_old, aux_old)
    if st != OK:
        return st
    for i in range(N):
        out[i] = w * out[i] + (1.0 - w) * out_old[i]
    if aux_old[A_FAST] > aux[A_FAST]:
        aux[A_FAST] = aux_old[A_FAST]
    return OK

