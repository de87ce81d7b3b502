"""The compiled (numba) oscillator kernel: the same equations as `cpg.reference`, written as loops.

Its arguments come in two named records, in the style of Pinocchio's Model/Data:

- `Model` (built by `pack` at every switch): what a step reads about the motions in use. Two
  slots, ACTIVE (the motion now followed) and PREVIOUS (the motion a blended switch comes from):
      params (2, P_ROWS, n): per joint P_Y_AVG, P_D_Y, P_D_V (limits) and P_B, P_K, P_D (gains);
      coef   (2, n, 1 + 2M): C_OFFSET, then the cos columns C_COS + k, then the sin columns
             C_COS + M + k (M >= each slot's harmonics, zero padded);
      scal   (3, S_SIZE): rows ACTIVE and PREVIOUS: S_OMEGA (rad/s), S_GAMMA, S_P (0 = exact
             psi), S_KIND (BOUNDED or UNBOUNDED), S_HARMONICS; row BLEND: B_ACTIVE (0/1), B_WEIGHT
             of the active slot, B_PHASE_OFFSET of the previous slot (s), B_ELAPSED and
             B_DURATION (s).
- `Data` (`make_data`, reused): the work arrays a step writes: trig (2, M) rows TRIG_COS/TRIG_SIN,
  work (WORK_ROWS, 2n+1) rows W_XS, W_K2, W_K3, W_K4, W_KN, backup (BACKUP_ROWS, 2n+1) rows
  BK_X, BK_K, BK_AUX (the stiff fallback's saved state), jac (2n+1, 2n+1).
- The state x (2n+1,) = [s1 (n), s2 (n), phi] and its derivative k travel together: RK4's last
  evaluation at the new state is kept as the next step's first stage (first-same-as-last), and it
  gives the outputs (ddy) at no extra cost. aux (AUX_SIZE,) holds A_V, A_U_MAX, A_FAST at the
  current state.

The compiled functions take the records' arrays as separate arguments (`*model, *data`): a
namedtuple or a structured array crossing from Python into numba costs about 1 us per array to
type-check, and inside numba a tuple of arrays costs reference counting at every access; flat
float arrays with named slots keep the step as fast as plain arrays. Nothing outside this module
indexes them: the oscillators use the accessors (`psi_exponent`, `blend_weight`, `set_gamma`,
`lyapunov`, `fast_rate`).
Kernels use error_model="numpy": a division by zero gives inf (caught as NONFINITE), never raises.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from cpg.status import NONFINITE, OK, PSI_DOMAIN

STIFF = 3  # internal: RK4 declined the step (dt beyond its stability region); never returned to callers
BOUNDED, UNBOUNDED = 0, 1

# slots of a Model (and the blend row of scal)
ACTIVE, PREVIOUS, BLEND = 0, 1, 2
# params rows
P_Y_AVG, P_D_Y, P_D_V, P_B, P_K, P_D = range(6)
P_ROWS = 6
# coef columns: the offset, then cos (M columns), then sin (M columns)
C_OFFSET, C_COS = 0, 1
# scal entries
S_OMEGA, S_GAMMA, S_P, S_KIND, S_HARMONICS = range(5)
S_SIZE = 5
# entries of the blend row
B_ACTIVE, B_WEIGHT, B_PHASE_OFFSET, B_ELAPSED, B_DURATION = range(5)
# aux entries
A_V, A_U_MAX, A_FAST = range(3)
AUX_SIZE = 3
# trig rows, work rows, backup rows
TRIG_COS, TRIG_SIN = 0, 1
W_XS, W_K2, W_K3, W_K4, W_KN = range(5)
WORK_ROWS = 5
BK_X, BK_K, BK_AUX = range(3)
BACKUP_ROWS = 3


class Model(NamedTuple):
    """The motions a step follows (see the module docstring for the named slots)."""

    params: np.ndarray   # (2, P_ROWS, n)
    coef: np.ndarray     # (2, n, 1 + 2M)
    scal: np.ndarray     # (3, S_SIZE): ACTIVE, PREVIOUS, BLEND rows


class Data(NamedTuple):
    """Work arrays of a step for n joints and up to M harmonics."""

    trig: np.ndarray     # (2, max(M, 1))
    work: np.ndarray     # (WORK_ROWS, 2n+1)
    backup: np.ndarray   # (BACKUP_ROWS, 2n+1): the stiff fallback's saved x, k, aux
    jac: np.ndarray      # (2n+1, 2n+1): implicit Euler's matrix


def pack(model, kind: int, previous: Model | None = None, blend_duration: float = 0.0,
         phase_offset: float = 0.0) -> Model:
    """The kernel `Model` of the active `cpg.reference.Model`; with `previous` (the packed model in
    use so far) and blend_duration > 0 (s), the PREVIOUS slot holds the motion blended out of, seen
    at phase phi + phase_offset (s)."""
    m = model.cos.shape[1]
    M = m
    blending = previous is not None and blend_duration > 0
    if blending:
        M = max(m, int(previous.scal[ACTIVE, S_HARMONICS]))
    n = model.offset.shape[0]
    params = np.zeros((2, P_ROWS, n))
    coef = np.zeros((2, n, 1 + 2 * M))
    scal = np.zeros((3, S_SIZE))
    scal[BLEND, B_WEIGHT] = 1.0
    params[ACTIVE, P_Y_AVG], params[ACTIVE, P_D_Y], params[ACTIVE, P_D_V] = model.y_avg, model.d_y, model.d_v
    params[ACTIVE, P_B], params[ACTIVE, P_K], params[ACTIVE, P_D] = model.B, model.K, model.D
    coef[ACTIVE, :, C_OFFSET] = model.offset
    coef[ACTIVE, :, C_COS:C_COS + m] = model.cos
    coef[ACTIVE, :, C_COS + M:C_COS + M + m] = model.sin
    scal[ACTIVE, S_OMEGA], scal[ACTIVE, S_GAMMA], scal[ACTIVE, S_P] = model.omega, model.gamma, model.p
    scal[ACTIVE, S_KIND], scal[ACTIVE, S_HARMONICS] = kind, m
    if blending:
        pm = int(previous.scal[ACTIVE, S_HARMONICS])
        pM = (previous.coef.shape[2] - 1) // 2
        old = previous.coef[ACTIVE]
        params[PREVIOUS] = previous.params[ACTIVE]
        coef[PREVIOUS, :, C_OFFSET] = old[:, C_OFFSET]
        coef[PREVIOUS, :, C_COS:C_COS + pm] = old[:, C_COS:C_COS + pm]
        coef[PREVIOUS, :, C_COS + M:C_COS + M + pm] = old[:, C_COS + pM:C_COS + pM + pm]
        scal[PREVIOUS] = previous.scal[ACTIVE]
        scal[BLEND, B_ACTIVE], scal[BLEND, B_WEIGHT], scal[BLEND, B_PHASE_OFFSET] = 1.0, 0.0, phase_offset
        scal[BLEND, B_ELAPSED], scal[BLEND, B_DURATION] = 0.0, blend_duration
    return Model(params, coef, scal)


def make_data(n: int, harmonics: int) -> Data:
    """Fresh work arrays for n joints and up to `harmonics` harmonics."""
    N = 2 * n + 1
    return Data(np.zeros((2, max(int(harmonics), 1))), np.zeros((WORK_ROWS, N)), np.zeros((BACKUP_ROWS, N)),
                np.zeros((N, N)))


def harmonics_of(model: Model) -> int:
    """Columns of the trig table a step with `model` needs (M)."""
    return (model.coef.shape[2] - 1) // 2


def make_aux(count: int | None = None) -> np.ndarray:
    """A zeroed aux vector (AUX_SIZE,), or (count, AUX_SIZE) for a batch."""
    return np.zeros(AUX_SIZE if count is None else (count, AUX_SIZE))


# -- accessors for the oscillators (Python side) ---------------------------------------------------
def psi_exponent(model: Model) -> float:
    """The saturation exponent p of the active motion; 0.0 means the exact psi."""
    return float(model.scal[ACTIVE, S_P])


def blend_weight(model: Model) -> float:
    """Weight of the active motion during a blended switch; 1.0 when no blend is active."""
    return float(model.scal[BLEND, B_WEIGHT]) if model.scal[BLEND, B_ACTIVE] else 1.0


def set_gamma(model: Model, gamma: float) -> None:
    """Change gamma of both slots in place (a blend in progress goes on)."""
    model.scal[ACTIVE, S_GAMMA] = model.scal[PREVIOUS, S_GAMMA] = gamma


def lyapunov(aux: np.ndarray) -> float:
    """V at the state `aux` was measured at."""
    return float(aux[A_V])


def fast_rate(aux: np.ndarray) -> float:
    """The stiff rate (1/s) at the state `aux` was measured at (see `rhs`)."""
    return float(aux[A_FAST])


# -- compiled -------------------------------------------------------------------------------------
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
    if scal[BLEND, B_ACTIVE] == 0.0:
        return False
    scal[BLEND, B_WEIGHT] = smoothstep((scal[BLEND, B_ELAPSED] + 0.5 * dt) / scal[BLEND, B_DURATION])
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def end_step(scal, dt):
    """Account a finished step of dt in the blend; ends the blend when it is complete."""
    if scal[BLEND, B_ACTIVE] != 0.0:
        scal[BLEND, B_ELAPSED] += dt
        if scal[BLEND, B_ELAPSED] >= scal[BLEND, B_DURATION]:
            scal[BLEND, B_ACTIVE] = 0.0
            scal[BLEND, B_WEIGHT] = 1.0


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
    for i in range(AUX_SIZE):
        aux[i] = aux_new[i]
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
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
    aux_new = np.empty(AUX_SIZE)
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
    xs = work[W_XS]
    fc = work[W_K2]
    kn = work[W_KN]
    aux_new = np.empty(AUX_SIZE)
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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
def advance(x, k, aux, dt, steps, params, coef, scal, trig, work, backup, jac, sample_every, first_step,
            samples, row0):
    """Run up to `steps` RK4 steps. After a step whose global index (first_step + i + 1) is a
    multiple of sample_every, write a row [phase, y, dy, ddy, V] into samples[row], row from row0.
    Returns (steps done, rows written, status); stops at the first non-OK status."""
    row = row0
    out = np.empty(samples.shape[1] - 1) if samples.shape[0] > 0 else np.empty(0)
    n = params.shape[2]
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
def step_batch(X, Kd, A, dt, params, coef, scal, trig, work, backup, jac, status):
    """One step for each of N oscillators sharing one motion and gains: X, Kd (N, 2n+1), A (N, AUX_SIZE).
    (No blended switches in a batch: the blend clock would advance once per oscillator.)"""
    for i in range(X.shape[0]):
        status[i] = robust_step(X[i], Kd[i], A[i], dt, params, coef, scal, trig, work, backup, jac)
