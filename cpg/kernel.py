"""The compiled (numba) oscillator kernel: the same equations as `cpg.reference`, written as loops.

The arguments are named records, in the style of Pinocchio's Model/Data:

- `Model`: what a step reads about the motions in use, built once per switch by `pack`. It holds
  two `Slot`s -- `active` (the motion now followed) and `previous` (the motion a blended switch
  comes from) -- and the `blend` record (`BLEND_DTYPE`: active, weight, phase_offset, elapsed,
  duration). A `Slot` holds the per-joint limits and gains (y_avg, d_y, d_v, B, K, D, each (n,)),
  the Fourier coefficients (offset (n,), cos and sin (n, M), M >= each slot's harmonics, zero
  padded) and its scalar constants `const` (`SLOT_DTYPE`: omega rad/s, gamma, p (0 = exact psi),
  kind (BOUNDED or UNBOUNDED), harmonics).
- `Data`: the work arrays a step writes (RK4 stages, the trig table, the stiff fallback's backup
  and Jacobian), made once per oscillator by `make_data` and reused.
- The state x (2n+1,) = [s1 (n), s2 (n), phi] and its derivative k (2n+1,) travel together:
  RK4's last evaluation at the new state is kept as the next step's first stage
  (first-same-as-last), and it gives the outputs (ddy) at no extra cost. `aux` is a one-element
  `AUX_DTYPE` record: V, u_max (max |u|) and fast (the stiff rate) at the current state.

Only this module reads or writes the records' fields; the oscillators use the accessors at the
end (`psi_exponent`, `blend_weight`, `set_gamma`, `lyapunov`, `fast_rate`).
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

#: Scalar constants of one packed motion.
SLOT_DTYPE = np.dtype([("omega", np.float64), ("gamma", np.float64), ("p", np.float64),
                       ("kind", np.int64), ("harmonics", np.int64)])
#: State of a blended switch: weight of the active slot, phase offset of the previous one (s),
#: time elapsed and total duration of the blend (s).
BLEND_DTYPE = np.dtype([("active", np.bool_), ("weight", np.float64), ("phase_offset", np.float64),
                        ("elapsed", np.float64), ("duration", np.float64)])
#: What the last right-hand side evaluation measured besides dx/dt.
AUX_DTYPE = np.dtype([("V", np.float64), ("u_max", np.float64), ("fast", np.float64)])


class Slot(NamedTuple):
    """One motion packed for the kernel: n joints, M coefficient columns (>= its harmonics)."""

    y_avg: np.ndarray    # (n,) rad, centre of the position range (bounded; 0 unbounded)
    d_y: np.ndarray      # (n,) rad, half range
    d_v: np.ndarray      # (n,) rad/s, speed limit
    B: np.ndarray        # (n,)
    K: np.ndarray        # (n,)
    D: np.ndarray        # (n,)
    offset: np.ndarray   # (n,) rad
    cos: np.ndarray      # (n, M) rad, column k-1 = harmonic k
    sin: np.ndarray      # (n, M) rad
    const: np.ndarray    # (1,) SLOT_DTYPE


class Model(NamedTuple):
    """The motions a step follows: the active slot, the slot blended out of, the blend state."""

    active: Slot
    previous: Slot
    blend: np.ndarray    # (1,) BLEND_DTYPE


class Data(NamedTuple):
    """Work arrays of a step for a state of N = 2n+1 entries and up to M harmonics."""

    trig_cos: np.ndarray   # (M,) cos(k omega phi)
    trig_sin: np.ndarray   # (M,) sin(k omega phi)
    xs: np.ndarray         # (N,) stage state
    k2: np.ndarray         # (N,) RK4 stages
    k3: np.ndarray
    k4: np.ndarray
    kn: np.ndarray         # (N,) derivative at the candidate state
    aux_new: np.ndarray    # (1,) AUX_DTYPE at the candidate state
    x_old: np.ndarray      # (N,) the state seen by the previous slot during a blend
    out_old: np.ndarray    # (N,) its derivative
    aux_old: np.ndarray    # (1,) AUX_DTYPE
    backup_x: np.ndarray   # (N,) the stiff fallback's saved state
    backup_k: np.ndarray   # (N,)
    backup_aux: np.ndarray  # (1,) AUX_DTYPE
    jac: np.ndarray        # (N, N) implicit Euler's matrix
    out: np.ndarray        # (3n+1,) outputs written by `advance`


def _slot(model, kind: int, M: int) -> Slot:
    n = model.offset.shape[0]
    m = model.cos.shape[1]
    cos = np.zeros((n, M))
    sin = np.zeros((n, M))
    cos[:, :m] = model.cos
    sin[:, :m] = model.sin
    const = np.zeros(1, SLOT_DTYPE)
    const[0] = (model.omega, model.gamma, model.p, kind, m)
    vec = [np.array(v, dtype=np.float64) for v in (model.y_avg, model.d_y, model.d_v, model.B, model.K, model.D)]
    return Slot(*vec, np.array(model.offset, dtype=np.float64), cos, sin, const)


def _padded(slot: Slot, M: int) -> Slot:
    m = slot.cos.shape[1]
    if m == M:
        return slot
    cos = np.zeros((slot.cos.shape[0], M))
    sin = np.zeros_like(cos)
    cos[:, :min(m, M)] = slot.cos[:, :M]
    sin[:, :min(m, M)] = slot.sin[:, :M]
    return slot._replace(cos=cos, sin=sin, const=slot.const.copy())


def pack(model, kind: int, previous: Model | None = None, blend_duration: float = 0.0,
         phase_offset: float = 0.0) -> Model:
    """The kernel `Model` for the active `cpg.reference.Model`; with `previous` (the packed model in
    use so far) and blend_duration > 0 (s), the previous slot holds the motion blended out of, seen
    at phase phi + phase_offset (s)."""
    m = model.cos.shape[1]
    blend = np.zeros(1, BLEND_DTYPE)
    blend[0]["weight"] = 1.0
    if previous is not None and blend_duration > 0:
        old = previous.active
        M = max(m, int(old.const[0]["harmonics"]))
        blend[0] = (True, 0.0, phase_offset, 0.0, blend_duration)
        return Model(_slot(model, kind, M), _padded(old, M), blend)
    active = _slot(model, kind, m)
    idle = active._replace(const=np.zeros(1, SLOT_DTYPE))
    return Model(active, idle, blend)


def make_data(n: int, harmonics: int) -> Data:
    """Fresh work arrays for n joints and up to `harmonics` harmonics."""
    N = 2 * n + 1
    M = max(int(harmonics), 1)
    return Data(np.zeros(M), np.zeros(M), *(np.zeros(N) for _ in range(5)), np.zeros(1, AUX_DTYPE),
                np.zeros(N), np.zeros(N), np.zeros(1, AUX_DTYPE), np.zeros(N), np.zeros(N),
                np.zeros(1, AUX_DTYPE), np.zeros((N, N)), np.zeros(3 * n + 1))


def harmonics_of(model: Model) -> int:
    """Columns of the trig table a step with `model` needs."""
    return int(model.active.cos.shape[1])


def make_aux(count: int = 1) -> np.ndarray:
    """`count` zeroed AUX_DTYPE records (one per oscillator)."""
    return np.zeros(count, AUX_DTYPE)


# -- accessors for the oscillators (Python side) ---------------------------------------------------
def psi_exponent(model: Model) -> float:
    """The saturation exponent p of the active motion; 0.0 means the exact psi."""
    return float(model.active.const[0]["p"])


def blend_weight(model: Model) -> float:
    """Weight of the active motion during a blended switch; 1.0 when no blend is active."""
    b = model.blend[0]
    return float(b["weight"]) if b["active"] else 1.0


def set_gamma(model: Model, gamma: float) -> None:
    """Change gamma of both slots in place (a blend in progress goes on)."""
    model.active.const[0]["gamma"] = gamma
    model.previous.const[0]["gamma"] = gamma


def lyapunov(aux: np.ndarray) -> float:
    """V at the state `aux` was measured at."""
    return float(aux[0]["V"])


def fast_rate(aux: np.ndarray) -> float:
    """The stiff rate (1/s) at the state `aux` was measured at (see `rhs`)."""
    return float(aux[0]["fast"])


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
def begin_step(blend, dt):
    """Set the blend weight for the coming step of dt (evaluated at its midpoint); returns True
    while a blend is active."""
    b = blend[0]
    if not b.active:
        return False
    b.weight = smoothstep((b.elapsed + 0.5 * dt) / b.duration)
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def end_step(blend, dt):
    """Account a finished step of dt in the blend; ends the blend when it is complete."""
    b = blend[0]
    if b.active:
        b.elapsed += dt
        if b.elapsed >= b.duration:
            b.active = False
            b.weight = 1.0


@njit(cache=True, nogil=True, error_model="numpy")
def _fill_trig(phi, omega, m, trig_cos, trig_sin):
    # cos(k w phi), sin(k w phi) by the angle-addition recurrence: two libm calls per evaluation
    c1 = math.cos(omega * phi)
    s1 = math.sin(omega * phi)
    ck, sk = 1.0, 0.0
    for k in range(m):
        ck, sk = ck * c1 - sk * s1, sk * c1 + ck * s1
        trig_cos[k] = ck
        trig_sin[k] = sk


@njit(cache=True, nogil=True, error_model="numpy")
def _desired_joint(j, offset, cos, sin, trig_cos, trig_sin, m, omega):
    f = offset[j]
    f1 = 0.0
    f2 = 0.0
    for k in range(m):
        w = omega * (k + 1)
        ca = cos[j, k]
        sa = sin[j, k]
        c = trig_cos[k]
        s = trig_sin[k]
        f += ca * c + sa * s
        f1 += w * (sa * c - ca * s)
        f2 -= w * w * (ca * c + sa * s)
    return f, f1, f2


@njit(cache=True, nogil=True, error_model="numpy")
def _rhs_single(x, slot, trig_cos, trig_sin, out, aux):
    """dx/dt of one motion (one slot); see `rhs`."""
    n = slot.offset.shape[0]
    c = slot.const[0]
    omega, gamma, p, kind, m = c.omega, c.gamma, c.p, c.kind, c.harmonics
    offset, cos, sin = slot.offset, slot.cos, slot.sin
    phi = x[2 * n]
    _fill_trig(phi, omega, m, trig_cos, trig_sin)
    V = 0.0
    W = 0.0
    umax = 0.0
    fast = 0.0
    if kind == UNBOUNDED:
        for j in range(n):
            f, f1, f2 = _desired_joint(j, offset, cos, sin, trig_cos, trig_sin, m, omega)
            B = slot.B[j]
            K = slot.K[j]
            e_s = x[j] - f
            e_ds = x[n + j] - f1
            out[j] = x[n + j]
            out[n + j] = f2 - B * e_ds - K * e_s
            W += e_s * K * f1 + e_ds * f2
            V += 0.5 * (K * e_s * e_s + e_ds * e_ds)
    else:
        for j in range(n):
            f, f1, f2 = _desired_joint(j, offset, cos, sin, trig_cos, trig_sin, m, omega)
            y_avg = slot.y_avg[j]
            d_y = slot.d_y[j]
            d_v = slot.d_v[j]
            B = slot.B[j]
            K = slot.K[j]
            D = slot.D[j]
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
    r = aux[0]
    r.V = V
    r.u_max = umax
    r.fast = fast
    if kind == BOUNDED and p == 0.0 and umax >= 1.0:
        return PSI_DOMAIN
    for i in range(2 * n + 1):
        if not math.isfinite(out[i]):
            return NONFINITE
    if not math.isfinite(V):
        return NONFINITE
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
def rhs(x, model, data, out, aux):
    """dx/dt into `out`, V, max |u| and the fast rate into `aux`; returns a status.

    The fast rate (1/s) is max_j (D_j / B_j) d_v,j / J_s1,j: the damping of s2 near a position limit,
    the stiff mode that explicit RK4 can only follow while dt times it stays below ~2.8.

    During a blended switch (model.blend active) the right-hand side is w f_new + (1 - w) f_old,
    both evaluated at the same shape state (the old motion at phase phi + its offset), with w rising
    smoothly from 0 to 1: the acceleration reference ddy then changes continuously instead of
    jumping at the switch. V, the psi status and the convergence theory are those of the new motion.
    """
    st = _rhs_single(x, model.active, data.trig_cos, data.trig_sin, out, aux)
    b = model.blend[0]
    if st != OK or not b.active:
        return st
    N = x.shape[0]
    w = b.weight
    xo = data.x_old
    for i in range(N):
        xo[i] = x[i]
    xo[N - 1] += b.phase_offset
    out_old = data.out_old
    aux_old = data.aux_old
    st = _rhs_single(xo, model.previous, data.trig_cos, data.trig_sin, out_old, aux_old)
    if st != OK:
        return st
    for i in range(N):
        out[i] = w * out[i] + (1.0 - w) * out_old[i]
    if aux_old[0].fast > aux[0].fast:
        aux[0].fast = aux_old[0].fast
    return OK


#: Stiff fallback: no state component may change by more than this per sub-step.
MAX_SUBSTEP_CHANGE = 0.05
#: Explicit RK4 is used while dt * (fast rate) stays below this (its real-axis stability bound is 2.78).
RK4_STABLE = 2.0


@njit(cache=True, nogil=True, error_model="numpy")
def _copy_aux(dst, src):
    d = dst[0]
    s = src[0]
    d.V = s.V
    d.u_max = s.u_max
    d.fast = s.fast


@njit(cache=True, nogil=True, error_model="numpy")
def _accept(x, k, aux, model, data):
    """Evaluate rhs at the candidate data.xs; if it is OK, make it the state (and its derivative k)."""
    xs, kn, aux_new = data.xs, data.kn, data.aux_new
    st = rhs(xs, model, data, kn, aux_new)
    if st != OK:
        return st
    for i in range(x.shape[0]):
        x[i] = xs[i]
        k[i] = kn[i]
    _copy_aux(aux, aux_new)
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
def rk4_step(x, k, aux, dt, model, data, check_stiff=False):
    """Advance x by one RK4 step of dt, in place. k must hold rhs(x) on entry and holds rhs(x_new)
    on return. On a non-OK status x, k, aux are left unchanged. With check_stiff, a step beyond
    RK4's stability region returns STIFF instead."""
    N = x.shape[0]
    xs = data.xs
    k2 = data.k2
    k3 = data.k3
    k4 = data.k4
    kn = data.kn
    aux_new = data.aux_new
    for i in range(N):
        if not math.isfinite(k[i]):
            # the cached derivative is bad (the state is stuck): re-evaluate to report why
            st = rhs(x, model, data, kn, aux_new)
            if st != OK:
                return st
            for q in range(N):
                k[q] = kn[q]
            break
    for i in range(N):
        xs[i] = x[i] + 0.5 * dt * k[i]
    st = rhs(xs, model, data, k2, aux_new)
    if st != OK:
        return st
    for i in range(N):
        xs[i] = x[i] + 0.5 * dt * k2[i]
    st = rhs(xs, model, data, k3, aux_new)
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
    st = rhs(xs, model, data, k4, aux_new)
    if st != OK:
        return st
    for i in range(N):
        xs[i] = x[i] + dt / 6.0 * (k[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not math.isfinite(xs[i]):
            return NONFINITE
    return _accept(x, k, aux, model, data)


#: Most a step may advance the highest harmonic's angle (rad). At 1 ms a 60-harmonic, 2 s gait moves
#: it 0.19 rad per step; in an AOS transient the phase can run hundreds of times faster than t.
MAX_HARMONIC_ADVANCE = 0.3
#: Smallest RK4 sub-step tried (as a fraction of dt) before the implicit fallback.
MIN_RK4_FRACTION = 1.0 / 64.0
#: Give up (and keep the state) after this many sub-steps within one step.
MAX_SUBSTEPS = 4000


@njit(cache=True, nogil=True, error_model="numpy")
def implicit_euler_step(x, k, aux, h, model, data):
    """One linearly implicit (Rosenbrock) Euler step: solve (I - h J) dx = h f(x), J by differences.

    L-stable, so the fast mode of a near-limit state (eigenvalue ~ -(D/B) d_v / J_s1, up to 1e10/s)
    does not limit h. On success x, k (= f(x_new)) and aux are updated; otherwise left unchanged.
    """
    N = x.shape[0]
    xs = data.xs
    fc = data.k2
    jac = data.jac
    aux_new = data.aux_new
    for c in range(N):
        for i in range(N):
            xs[i] = x[i]
        delta = 1e-7 * max(1.0, abs(x[c]))
        xs[c] = x[c] + delta
        st = rhs(xs, model, data, fc, aux_new)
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
    return _accept(x, k, aux, model, data)


@njit(cache=True, nogil=True, error_model="numpy")
def robust_step(x, k, aux, dt, model, data):
    """One step of dt that survives stiff moments.

    Near a position limit J_s1 -> 0 and ds1, ds2 scale like 1/J_s1 (docs/math.md, "Discrete time"):
    from 1e-9 rad off a limit, moving towards it, s2 has a mode with a time constant below a
    nanosecond while the motion itself stays O(1); with many harmonics and gamma >> 1 the phase
    equation can be as stiff. When the plain RK4 step fails, is beyond RK4's stability region
    (detected from its stages), or would move the highest harmonic's angle by more than
    MAX_HARMONIC_ADVANCE (the phase running fast in an AOS transient: accuracy, not stability), dt
    is covered by sub-steps sized so that no state component moves by more than MAX_SUBSTEP_CHANGE,
    each by RK4 at the largest stable fraction of it (down to dt * MIN_RK4_FRACTION) and by implicit
    Euler only where even that is unstable. The same happens, without trying RK4 first, whenever dt
    times the fast rate is beyond RK4's stability region. Returns a status; on failure x, k, aux
    are as before the call.
    """
    blending = begin_step(model.blend, dt)
    if blending:
        # k was evaluated with the previous step's weight: re-evaluate it with this step's
        st = rhs(x, model, data, k, aux)
        if st != OK:
            return st
    st = _robust_step(x, k, aux, dt, model, data)
    if st == OK and blending:
        end_step(model.blend, dt)
    return st


@njit(cache=True, nogil=True, error_model="numpy")
def _robust_step(x, k, aux, dt, model, data):
    N = x.shape[0]
    # the highest harmonic's angular rate (rad/s of phase) of the motions in use
    ca = model.active.const[0]
    wmax = ca.omega * ca.harmonics
    if model.blend[0].active:
        cp = model.previous.const[0]
        if cp.omega * cp.harmonics > wmax:
            wmax = cp.omega * cp.harmonics
    if aux[0].fast * dt < RK4_STABLE and wmax * abs(k[N - 1]) * dt < MAX_HARMONIC_ADVANCE:
        st = rk4_step(x, k, aux, dt, model, data, True)
        if st != NONFINITE and st != STIFF:
            return st
    backup_x, backup_k, backup_aux = data.backup_x, data.backup_k, data.backup_aux
    for i in range(N):
        backup_x[i] = x[i]
        backup_k[i] = k[i]
    _copy_aux(backup_aux, aux)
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
        if aux[0].fast * min(h, dt * MIN_RK4_FRACTION) < RK4_STABLE:   # else no RK4 fraction can be stable
            st = rk4_step(x, k, aux, h_rk, model, data, True)
            while (st == STIFF or st == NONFINITE) and h_rk > dt * MIN_RK4_FRACTION:
                h_rk *= 0.5
                st = rk4_step(x, k, aux, h_rk, model, data, True)
        if st == STIFF or st == NONFINITE:
            st = implicit_euler_step(x, k, aux, h, model, data)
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
            x[i] = backup_x[i]
            k[i] = backup_k[i]
        _copy_aux(aux, backup_aux)
        return st if st != OK else NONFINITE
    return OK


@njit(cache=True, nogil=True, error_model="numpy")
def outputs(x, k, aux, model, out):
    """Fill out (3n+1,) = [y (n), dy (n), ddy (n), V] from the state and its derivative."""
    slot = model.active
    n = slot.offset.shape[0]
    if slot.const[0].kind == UNBOUNDED:
        for j in range(n):
            out[j] = x[j]
            out[n + j] = x[n + j]
            out[2 * n + j] = k[n + j]
    else:
        for j in range(n):
            t1 = math.tanh(x[j])
            t2 = math.tanh(x[n + j])
            out[j] = slot.y_avg[j] + slot.d_y[j] * t1
            out[n + j] = slot.d_v[j] * t2
            out[2 * n + j] = slot.d_v[j] * (1.0 - t2 * t2) * k[n + j]
    out[3 * n] = aux[0].V


@njit(cache=True, nogil=True, error_model="numpy")
def advance(x, k, aux, dt, steps, model, data, sample_every, first_step, samples, row0):
    """Run up to `steps` steps. After a step whose global index (first_step + i + 1) is a
    multiple of sample_every, write a row [phase, y, dy, ddy, V] into samples[row], row from row0.
    Returns (steps done, rows written, status); stops at the first non-OK status."""
    row = row0
    out = data.out
    n = model.active.offset.shape[0]
    for i in range(steps):
        st = robust_step(x, k, aux, dt, model, data)
        if st != OK:
            return i, row - row0, st
        if sample_every > 0 and (first_step + i + 1) % sample_every == 0 and row < samples.shape[0]:
            outputs(x, k, aux, model, out)
            samples[row, 0] = x[2 * n]
            for c in range(out.shape[0]):
                samples[row, 1 + c] = out[c]
            row += 1
    return steps, row - row0, OK


@njit(cache=True, nogil=True, error_model="numpy")
def step_batch(X, Kd, A, dt, model, data, status):
    """One step for each of N oscillators sharing one motion and gains: X, Kd (N, 2n+1), A (N,)
    AUX_DTYPE records. (No blended switches in a batch: the blend clock would advance once per
    oscillator.)"""
    for i in range(X.shape[0]):
        status[i] = robust_step(X[i], Kd[i], A[i:i + 1], dt, model, data)
