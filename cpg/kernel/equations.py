"""The compiled right-hand side: dx/dt of one motion (`_rhs_single`) and of a blended switch (`rhs`).

The same equations as `cpg.reference`, written as loops over the joints; argument layout in
`cpg.kernel`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cpg.kernel.layout import (A_FAST, A_U_MAX, A_V, ACTIVE, AUX_SIZE, B_ACTIVE, B_PHASE_OFFSET, B_WEIGHT,
                               BLEND, BOUNDED, C_COS, C_OFFSET, P_B, P_D, P_D_V, P_D_Y, P_K, P_Y_AVG,
                               PREVIOUS, S_GAMMA, S_HARMONICS, S_KIND, S_OMEGA, S_P, TRIG_COS, TRIG_SIN,
                               UNBOUNDED)
from cpg.status import NONFINITE, OK, PSI_DOMAIN


@njit(cache=True, nogil=True, error_model="numpy")
def _fill_trig(phi, omega, m, trig):
    # cos(k w phi), sin(k w phi) by the angle-addition recurrence: two libm calls per evaluation
    c1 = math.cos(omega * phi)
    s1 = math.sin(omega * phi)
    ck, sk = 1.0, 0.0
    for k in range(m):
        ck, sk = ck * c1 - sk * s1, sk * c1 + ck * s1
        trig[TRIG_COS, k] = ck
        trig[TRIG_SIN, k] = sk


@njit(cache=True, nogil=True, error_model="numpy")
def _desired_joint(j, coef, trig, m, M, omega):
    f = coef[j, C_OFFSET]
    f1 = 0.0
    f2 = 0.0
    for k in range(m):
        w = omega * (k + 1)
        ca = coef[j, C_COS + k]
        sa = coef[j, C_COS + M + k]
        c = trig[TRIG_COS, k]
        s = trig[TRIG_SIN, k]
        f += ca * c + sa * s
        f1 += w * (sa * c - ca * s)
        f2 -= w * w * (ca * c + sa * s)
    return f, f1, f2


@njit(cache=True, nogil=True, error_model="numpy")
def _rhs_single(x, params, coef, scal, trig, out, aux):
    """dx/dt of one motion (one slot of the packed arrays); see `rhs`."""
    n = params.shape[1]
    M = (coef.shape[1] - 1) // 2
    omega, gamma, p, kind, m = scal[S_OMEGA], scal[S_GAMMA], scal[S_P], scal[S_KIND], int(scal[S_HARMONICS])
    phi = x[2 * n]
    _fill_trig(phi, omega, m, trig)
    V = 0.0
    W = 0.0
    umax = 0.0
    fast = 0.0
    if kind == UNBOUNDED:
        for j in range(n):
            f, f1, f2 = _desired_joint(j, coef, trig, m, M, omega)
            B = params[P_B, j]
            K = params[P_K, j]
            e_s = x[j] - f
            e_ds = x[n + j] - f1
            out[j] = x[n + j]
            out[n + j] = f2 - B * e_ds - K * e_s
            W += e_s * K * f1 + e_ds * f2
            V += 0.5 * (K * e_s * e_s + e_ds * e_ds)
    else:
        for j in range(n):
            f, f1, f2 = _desired_joint(j, coef, trig, m, M, omega)
            y_avg = params[P_Y_AVG, j]
            d_y = params[P_D_Y, j]
            d_v = params[P_D_V, j]
            B = params[P_B, j]
            K = params[P_K, j]
            D = params[P_D, j]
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


@njit(cache=True, nogil=True, error_model="numpy")
def rhs(x, params, coef, scal, trig, out, aux):
    """dx/dt into `out`, V, max |u| and the fast rate into aux (A_V, A_U_MAX, A_FAST); returns a status.

    The fast rate (1/s) is max_j (D_j / B_j) d_v,j / J_s1,j: the damping of s2 near a position limit,
    the stiff mode that explicit RK4 can only follow while dt times it stays below ~2.8.

    During a blended switch (scal[BLEND, B_ACTIVE] = 1) the right-hand side is w f_new + (1 - w) f_old, both
    evaluated at the same shape state (the old motion at phase phi + its offset), with w rising
    smoothly from 0 to 1: the acceleration reference ddy then changes continuously instead of
    jumping at the switch. V, the psi status and the convergence theory are those of the new motion.
    """
    st = _rhs_single(x, params[ACTIVE], coef[ACTIVE], scal[ACTIVE], trig, out, aux)
    if st != OK or scal[BLEND, B_ACTIVE] == 0.0:
        return st
    N = x.shape[0]
    w = scal[BLEND, B_WEIGHT]
    xo = x.copy()
    xo[N - 1] += scal[BLEND, B_PHASE_OFFSET]
    out_old = np.empty(N)
    aux_old = np.empty(AUX_SIZE)
    st = _rhs_single(xo, params[PREVIOUS], coef[PREVIOUS], scal[PREVIOUS], trig, out_old, aux_old)
    if st != OK:
        return st
    for i in range(N):
        out[i] = w * out[i] + (1.0 - w) * out_old[i]
    if aux_old[A_FAST] > aux[A_FAST]:
        aux[A_FAST] = aux_old[A_FAST]
    return OK
