"""The oscillators' right-hand sides in plain numpy: the readable reference for the compiled kernel.

Every line follows docs/math.md (the equations as implemented, with the two corrections to the
printed paper). All gain
matrices are diagonal, so every product is element-wise per joint. Shapes: n joints; the state of
the bounded oscillator is x = [s1 (n), s2 (n), phi], of the unbounded one x = [s (n), ds (n), phi].

`cpg.kernel` is the fast (numba) transliteration; tests check that both agree to rounding.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from cpg.motion import fourier_series
from cpg.status import NONFINITE, OK, PSI_DOMAIN


class Model(NamedTuple):
    """Everything the right-hand side needs besides the state.

    offset (n,), cos (n, m), sin (n, m): the motion's Fourier coefficients (rad);
    omega: 2 pi / T for the period T the motion is played at (rad/s);
    y_avg, d_y (n,) rad and d_v (n,) rad/s: centre, half range and speed limit (bounded only);
    B, K, D (n,): gains; gamma >= 0; p: 0 for the exact psi, > 0 for the smooth saturation.
    """

    offset: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    omega: float
    y_avg: np.ndarray
    d_y: np.ndarray
    d_v: np.ndarray
    B: np.ndarray
    K: np.ndarray
    D: np.ndarray
    gamma: float
    p: float


def desired(phi: float, model: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f, f', f'' at phase phi (s), each shape (n,)."""
    f, f1, f2, _ = fourier_series(model.offset, model.cos, model.sin, model.omega, [phi])
    return f[0], f1[0], f2[0]


def saturate(u: np.ndarray, p: float) -> tuple[np.ndarray, np.ndarray]:
    """sat(u, p) = u / (1 + |u|^p)^(1/p) and d sat/du = (1 + |u|^p)^(-1/p - 1); p = 0: identity."""
    if p == 0:
        return u, np.ones_like(u)
    q = 1.0 + np.abs(u) ** p
    return u * q ** (-1.0 / p), q ** (-1.0 / p - 1.0)


def bounded_terms(x: np.ndarray, model: Model) -> dict[str, np.ndarray]:
    """All intermediate quantities of the bounded oscillator (docs/math.md, "Bounded-output oscillator") at state x."""
    n = model.offset.shape[0]
    s1, s2, phi = x[:n], x[n:2 * n], x[2 * n]
    f, f1, f2 = desired(phi, model)
    d_y, d_v = model.d_y, model.d_v
    a = (f - model.y_avg) / d_y
    b = f1 / d_v
    g_p = np.arctanh(a)
    J_gp = d_y * (1.0 - a**2)
    t1, t2 = np.tanh(s1), np.tanh(s2)
    J_s1 = d_y / np.cosh(s1) ** 2                  # d_y (1 - tanh^2), accurate near the limits
    u = J_s1 / J_gp * b
    sat_u, dsat = saturate(u, model.p)
    with np.errstate(divide="ignore", invalid="ignore"):
        psi = np.arctanh(sat_u)
    J_psi = d_v * (1.0 - sat_u**2)
    e1, e2 = s1 - g_p, s2 - psi
    dg_p = f1 / J_gp                               # g_p' = J_gp^-1 f'
    psi_phi = dsat * J_s1 / (J_psi * J_gp) * (f2 + 2.0 * d_v**2 * a * b**2 / J_gp)
    psi_t = -2.0 * dsat * d_v**2 * t1 * t2 * b / (J_psi * J_gp)   # erratum A: with J_gp^-1 b
    B, K, D = model.B, model.K, model.D
    W = float(np.dot(D * e1 + B * e2, dg_p) + np.dot(B * e1 + K * e2, psi_phi))
    ds1 = d_v * t2 / J_s1
    ds2 = psi_phi + psi_t - B * e1 - K * e2 - D / B * d_v / J_s1 * (t2 - sat_u)
    dphi = 1.0 + model.gamma * W
    V = 0.5 * float(np.sum(D * e1**2 + 2.0 * B * e1 * e2 + K * e2**2))
    return dict(f=f, f1=f1, f2=f2, a=a, b=b, g_p=g_p, J_gp=J_gp, J_s1=J_s1, u=u, sat_u=sat_u, psi=psi,
                J_psi=J_psi, e1=e1, e2=e2, dg_p=dg_p, psi_phi=psi_phi, psi_t=psi_t, W=W,
                ds1=ds1, ds2=ds2, dphi=dphi, V=V)


def lyapunov_at_phases(x: np.ndarray, model: Model, phis: np.ndarray, bounded: bool = True) -> np.ndarray:
    """V3 (bounded) or V1 (unbounded) of the state x if its phase were each of phis, shape (N,).

    Vectorised over phases: used to re-anchor the phase on a switch (`phase_on_switch="nearest"`).
    """
    n = model.offset.shape[0]
    f, f1, _, _ = fourier_series(model.offset, model.cos, model.sin, model.omega, phis)   # (N, n)
    s1, s2 = x[:n], x[n:2 * n]
    if not bounded:
        e_s, e_ds = s1 - f, s2 - f1
        return 0.5 * np.sum(model.K * e_s**2 + e_ds**2, axis=1)
    a = (f - model.y_avg) / model.d_y
    b = f1 / model.d_v
    J_gp = model.d_y * (1.0 - a**2)
    J_s1 = model.d_y / np.cosh(s1) ** 2
    sat_u, _ = saturate(J_s1 / J_gp * b, model.p)
    with np.errstate(divide="ignore", invalid="ignore"):
        e1 = s1 - np.arctanh(a)
        e2 = s2 - np.arctanh(sat_u)
    V = 0.5 * np.sum(model.D * e1**2 + 2.0 * model.B * e1 * e2 + model.K * e2**2, axis=1)
    return np.where(np.isfinite(V), V, np.inf)


def bounded_rhs(x: np.ndarray, model: Model) -> tuple[np.ndarray, float, int]:
    """(dx/dt (2n+1,), V3, status) of the bounded-output oscillator (paper eq. BMDVO)."""
    t = bounded_terms(x, model)
    status = OK
    if model.p == 0 and np.any(np.abs(t["u"]) >= 1.0):
        status = PSI_DOMAIN
    dx = np.concatenate([t["ds1"], t["ds2"], [t["dphi"]]])
    if status == OK and not (np.all(np.isfinite(dx)) and math.isfinite(t["V"])):
        status = NONFINITE
    return dx, t["V"], status


def unbounded_rhs(x: np.ndarray, model: Model) -> tuple[np.ndarray, float, int]:
    """(dx/dt (2n+1,), V1, status) of the unbounded programmable oscillator (paper eq. MDVO)."""
    n = model.offset.shape[0]
    s, ds, phi = x[:n], x[n:2 * n], x[2 * n]
    f, f1, f2 = desired(phi, model)
    e_s, e_ds = s - f, ds - f1
    dds = f2 - model.B * e_ds - model.K * e_s
    dphi = 1.0 + model.gamma * (np.dot(e_s, model.K * f1) + np.dot(e_ds, f2))
    V = 0.5 * float(np.dot(e_s, model.K * e_s) + np.dot(e_ds, e_ds))
    dx = np.concatenate([ds, dds, [dphi]])
    status = OK if np.all(np.isfinite(dx)) and math.isfinite(V) else NONFINITE
    return dx, V, status


def rk4_step(rhs, x: np.ndarray, dt: float, model: Model) -> tuple[np.ndarray, int]:
    """One classic RK4 step of `rhs` from x; returns (new state, status). A bad status keeps x."""
    k1, _, st1 = rhs(x, model)
    k2, _, st2 = rhs(x + 0.5 * dt * k1, model)
    k3, _, st3 = rhs(x + 0.5 * dt * k2, model)
    k4, _, st4 = rhs(x + dt * k3, model)
    status = max(st1, st2, st3, st4)
    if status != OK:
        return x.copy(), status
    x_new = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if not np.all(np.isfinite(x_new)):
        return x.copy(), NONFINITE
    return x_new, OK
