"""ZMP gait design for the seven-link biped (the paper's recipe), and the standing posture.

One gait is one *stride* (two steps, period 2 T) in the stride-periodic coordinates of
`experiments.biped.model`: leg A supports in the first step, leg B in the second, and at the end of
the stride the robot is where it started, 2 L further on, so every angle is periodic and
continuous (no relabelling at the support exchange).

Design time s in [0, 2 T), each step = double support (fraction `ds_fraction` of T) then
single support:

    [0, bT)        double support, B behind at x = -L, A in front at x = 0
    [bT, T)        A supports, B swings from -L to +L
    [T, T + bT)    double support, A behind at 0, B in front at L
    [T + bT, 2T)   B supports, A swings from 0 to 2 L

Steps of the design:
 1. hip at a constant height; swing ankle on a C2 x path (a smooth trapezoid in rate) and a
    C2 bump in y (both soles parallel to the ground);
 2. the ZMP plan: inside the supporting foot during single support (rolling from behind to
    ahead of the foot's middle), a cubic Hermite from foot to foot in double support;
 3. the COM path x_c from the cart-table model g zmp = g x_c - h x_c'' (periodic solution by
    FFT; h = mean COM height of the design); the hip follows the first COM path;
 4. leg inverse kinematics (knees forward) at every sample instant;
 5. the torso angle theta0 that puts the whole-body COM on x_c;
 6. (ours) the multibody ZMP of the result is computed with the paper's formula and its error
    against the plan is fed back through the cart-table model into x_c (steps 5-6 repeated
    until the error is under a millimetre), so the *multibody* ZMP, not only the cart-table
    one, follows the plan;
 7. a Fourier fit of every joint; the phase origin is moved to the middle of A's single support
    (B's ankle passing A's), the stride instant closest to the standing posture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from experiments.biped import model as M
from experiments.biped import spectral

SAMPLES_PER_STRIDE = 1024
EXTENSION_MAX = 0.98          # hip-ankle distance at most this fraction of the leg length
HIP_HEIGHT_MAX = 0.80         # m, the preferred (highest) hip height
ZMP_ITERATIONS = 30
ZMP_TOLERANCE = 1e-3          # m
FIT_TOLERANCE = math.radians(0.05)  # largest joint-angle error of the Fourier fit
FIT_ZMP_TOLERANCE = 0.005     # m, largest multibody-ZMP change the fit may cause
HARMONICS_MAX = 60
LEAN_MAX = math.radians(12.0)  # largest mean forward torso lean the design may use
SWING_RAMP = 0.15             # share of the swing spent speeding up (and slowing down)


@dataclass(frozen=True)
class GaitSpec:
    """What to design. Lengths in m, times in s.

    Attributes:
        step_length: L, distance between consecutive footholds.
        step_time: T, one step; the stride (the motion's period) is 2 T.
        ds_fraction: double-support share of each step.
        clearance: peak height of the swinging sole; default 0.02 + 0.1 L, at most 0.05.
        hip_height: constant hip height; default the highest (<= HIP_HEIGHT_MAX) that keeps
            every leg within EXTENSION_MAX of full stretch.
        zmp_roll: how far the ZMP moves forward inside the supporting foot during single
            support; default min(0.09, L / 2).
        hip_lag: how far the hip runs behind the planned COM (the torso leans forward to make
            it up); default: what balances the front and rear leg stretch (see `_lean_shift`).
    """

    step_length: float
    step_time: float
    ds_fraction: float = 0.1
    clearance: float | None = None
    hip_height: float | None = None
    zmp_roll: float | None = None
    hip_lag: float | None = None

    def __post_init__(self):
        for key, lo, hi in (("step_length", 0.0, 1.2), ("step_time", 0.2, 20.0), ("ds_fraction", 0.05, 0.6)):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo < v <= hi):
                raise ValueError(f"gait {key} is {v!r}; allowed: a number in ({lo}, {hi}]")

    @property
    def name(self) -> str:
        return f"walk_L{round(self.step_length * 100):d}_T{self.step_time:g}"

    @property
    def stride_period(self) -> float:
        return 2.0 * self.step_time

    @property
    def swing_clearance(self) -> float:
        return self.clearance if self.clearance is not None else min(0.05, 0.02 + 0.1 * self.step_length)

    @property
    def roll(self) -> float:
        return self.zmp_roll if self.zmp_roll is not None else min(0.09, 0.5 * self.step_length)


#: the paper's five gaits (step length m, step time s), in timeline order
#: (the two fast gaits swing lower, and the 80 cm step rolls the ZMP further inside the foot,
#: to keep speed margin and theta3 inside its bound; see README)
PAPER_GAITS: tuple[GaitSpec, ...] = (
    GaitSpec(0.50, 2.0), GaitSpec(0.50, 1.0, clearance=0.03), GaitSpec(0.80, 1.7, clearance=0.03, zmp_roll=0.15),
    GaitSpec(0.20, 4.0), GaitSpec(0.10, 4.0),
)
STANDING_NAME = "standing"


@dataclass
class StrideSamples:
    """The sampled design over one stride (design time s, before the phase shift), N samples."""

    s: np.ndarray                 # (N,) s
    theta: np.ndarray             # (N, 6) rad
    hip: np.ndarray               # (N, 2) m, world
    ankle_a: np.ndarray           # (N, 2) m, world
    ankle_b: np.ndarray           # (N, 2) m, world
    zmp_plan: np.ndarray          # (N,) m, world
    com_plan: np.ndarray          # (N,) m, world
    support: np.ndarray           # (N,) 'a' / 'b' / 'ab' (double support)
    com_height: float
    zmp_iterations: int
    zmp_plan_error: float          # max |multibody ZMP - plan| of the sampled design (m)


@dataclass
class GaitDesign:
    """A designed gait: the Fourier motion the CPG plays and the numbers that vouch for it."""

    spec: GaitSpec
    offset: np.ndarray            # (6,) rad
    cos: np.ndarray               # (6, m) rad
    sin: np.ndarray               # (6, m) rad
    phase_shift: float            # design time s at phase 0 (s)
    hip_height: float
    samples: StrideSamples
    metrics: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def period(self) -> float:
        return self.spec.stride_period

    def motion(self):
        """The `cpg.FourierMotion` (nominal period = stride period 2 T)."""
        from cpg import FourierMotion

        return FourierMotion(offset=self.offset, cos=self.cos, sin=self.sin, period=self.period, name=self.name)


# -- small building blocks -------------------------------------------------------------------

def _smooth_trapezoid(u: np.ndarray, ramp: float | None = None) -> np.ndarray:
    """0 -> 1 on u in [0, 1]: the rate rises (smoothstep) over `ramp`, stays flat, and falls
    over the last `ramp`, so rate and acceleration are 0 at both ends (C2 path) and the peak
    rate is only 1 / (1 - ramp) times the mean (1.875 for a minimum-jerk path)."""
    u = np.clip(u, 0.0, 1.0)
    r = SWING_RAMP if ramp is None else ramp
    peak = 1.0 / (1.0 - r)

    def rise(x):  # integral over [0, x] of the smoothstep 3 t^2 - 2 t^3, t = x / r
        t = x / r
        return r * (t ** 3 - 0.5 * t ** 4)

    middle = peak * (0.5 * r + (u - r))
    return np.where(u < r, peak * rise(u), np.where(u <= 1 - r, middle, 1.0 - peak * rise(1.0 - u)))


def _bump(u: np.ndarray) -> np.ndarray:
    """C2 bump, 0 at both ends (with zero rate and acceleration), 1 at u = 1/2."""
    u = np.clip(u, 0.0, 1.0)
    return 64.0 * u ** 3 * (1 - u) ** 3


def _hermite(u: np.ndarray, p0: float, p1: float, v0: float, v1: float, duration: float) -> np.ndarray:
    """Cubic Hermite from p0 (rate v0) to p1 (rate v1) over `duration`, u in [0, 1]."""
    h00 = 2 * u ** 3 - 3 * u ** 2 + 1
    h10 = u ** 3 - 2 * u ** 2 + u
    h01 = -2 * u ** 3 + 3 * u ** 2
    h11 = u ** 3 - u ** 2
    return h00 * p0 + h10 * duration * v0 + h01 * p1 + h11 * duration * v1


def leg_ik(hip: np.ndarray, ankle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knee-forward two-link IK of one leg.

    Args:
        hip, ankle: (N, 2) positions (m).
    Returns: (shank direction ankle->knee, thigh direction knee->hip), each (N,) rad.
    Raises ValueError if a sample is out of reach.
    """
    ls, lt = M.SHANK_LENGTH, M.THIGH_LENGTH
    d_vec = hip - ankle
    d = np.linalg.norm(d_vec, axis=1)
    if np.any(d >= ls + lt) or np.any(d <= abs(ls - lt)):
        raise ValueError(f"hip-ankle distance {d.max():.4f} m is out of the leg's reach ({ls + lt:.4f} m)")
    u = d_vec / d[:, None]
    a = (ls ** 2 - lt ** 2 + d ** 2) / (2 * d)
    h = np.sqrt(np.maximum(ls ** 2 - a ** 2, 0.0))
    normal = np.stack([u[:, 1], -u[:, 0]], axis=1)   # u turned -90 deg: forward when u points up
    knee = ankle + a[:, None] * u + h[:, None] * normal
    shank = np.arctan2(knee[:, 1] - ankle[:, 1], knee[:, 0] - ankle[:, 0])
    thigh = np.arctan2(hip[:, 1] - knee[:, 1], hip[:, 0] - knee[:, 0])
    return shank, thigh


def _torso_angle(theta: np.ndarray, hip_x: np.ndarray, ankle_a: np.ndarray, com_x: np.ndarray) -> np.ndarray:
    """theta0 (N,) that puts the whole-body COM x at com_x, the lower body given (theta0 ignored)."""
    trial = theta.copy()
    trial[:, 5] = math.pi / 2                         # torso upright: its COM right above the hip
    k = M.kinematics(trial)
    coms_x = k.coms[..., 0] + ankle_a[:, None, 0]
    others = (M.LINK_MASSES * coms_x).sum(axis=1) - M.TORSO_MASS * coms_x[:, 3]
    c = (M.TOTAL_MASS * com_x - others - M.TORSO_MASS * hip_x) / (M.TORSO_MASS * M.TORSO_COM)
    if np.any(np.abs(c) >= 1.0):
        raise ValueError("the torso cannot reach the planned COM (|cos theta0| >= 1)")
    return np.arccos(c)


def support_of(s: np.ndarray, spec: GaitSpec) -> np.ndarray:
    """'ab' in double support, else the supporting leg, at design times s (N,)."""
    T, b = spec.step_time, spec.ds_fraction
    s = np.mod(s, 2 * T)
    out = np.full(s.shape, "a", dtype=object)
    out[(s >= T + b * T)] = "b"
    out[(s < b * T) | ((s >= T) & (s < T + b * T))] = "ab"
    return out


def _feet(s: np.ndarray, spec: GaitSpec) -> tuple[np.ndarray, np.ndarray]:
    """World ankle positions (N, 2) of legs A and B over one stride."""
    T, b, L, c = spec.step_time, spec.ds_fraction, spec.step_length, spec.swing_clearance
    swing = (1 - b) * T
    ua = (s - (T + b * T)) / swing                 # A swings in [T + bT, 2T)
    ub = (s - b * T) / swing                       # B swings in [bT, T)
    a_x = np.where(s < T + b * T, 0.0, 2 * L * _smooth_trapezoid(ua))
    a_y = np.where(s < T + b * T, 0.0, c * _bump(ua))
    b_x = np.where(s < b * T, -L, np.where(s < T, -L + 2 * L * _smooth_trapezoid(ub), L))
    b_y = np.where((s >= b * T) & (s < T), c * _bump(ub), 0.0)
    return np.stack([a_x, a_y], 1), np.stack([b_x, b_y], 1)


def _zmp_plan(s: np.ndarray, spec: GaitSpec) -> np.ndarray:
    """Planned ZMP x (N,) over one stride: rolling inside the support foot, Hermite in DS."""
    T, b, L, roll = spec.step_time, spec.ds_fraction, spec.step_length, spec.roll
    mid = M.FOOT_COM                                 # middle of the sole, ahead of the ankle
    z0, z1 = mid - roll / 2, mid + roll / 2
    ss, ds = (1 - b) * T, b * T
    v = roll / ss
    out = np.empty_like(s)
    for i, si in enumerate(s):
        if si < ds:                                   # B (at -L) -> A (at 0)
            out[i] = _hermite(si / ds, -L + z1, z0, v, v, ds)
        elif si < T:
            out[i] = z0 + v * (si - ds)
        elif si < T + ds:                             # A (at 0) -> B (at L)
            out[i] = _hermite((si - T) / ds, z1, L + z0, v, v, ds)
        else:
            out[i] = L + z0 + v * (si - T - ds)
    return out


def _lower_body(hip: np.ndarray, ankle_a: np.ndarray, ankle_b: np.ndarray) -> np.ndarray:
    """theta (N, 6) with theta0 = 90 deg placeholder, from leg IK."""
    sa, ta = leg_ik(hip, ankle_a)
    sb, tb = leg_ik(hip, ankle_b)
    theta = np.empty((hip.shape[0], 6))
    theta[:, 0] = np.mod(sa, 2 * math.pi)
    theta[:, 1] = np.mod(ta, 2 * math.pi)
    thigh_b_down = np.mod(tb + math.pi, 2 * math.pi)      # hip -> knee B
    theta[:, 2] = np.mod(thigh_b_down - theta[:, 1], 2 * math.pi)
    theta[:, 3] = np.mod(sb + math.pi, 2 * math.pi)       # knee B -> ankle B
    theta[:, 4] = math.pi / 2
    theta[:, 5] = math.pi / 2
    return theta


def multibody_zmp(theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, root_x: np.ndarray,
                  root: np.ndarray) -> np.ndarray:
    """Paper's ZMP (N,) for joint samples with the ankle of `root` ('a'/'b' per sample) fixed on
    the ground at world x = root_x (N,)."""
    k = M.kinematics(theta, dtheta, ddtheta)
    kb = k.relative_to("b")
    is_b = (root == "b")[:, None, None]
    coms = np.where(is_b, kb.coms, k.coms)
    coms_dd = np.where(is_b, kb.coms_dd, k.coms_dd)
    coms = coms + np.stack([root_x, np.zeros_like(root_x)], 1)[:, None, :]
    return M.zmp_x(coms, coms_dd)


def _root_for_design(s: np.ndarray, spec: GaitSpec) -> np.ndarray:
    """A foot on the ground at each design instant (A until mid double support, then B)."""
    T, b = spec.step_time, spec.ds_fraction
    s = np.mod(s, 2 * T)
    return np.where((s >= b * T / 2) & (s < T + b * T / 2), "a", "b")


# -- the design --------------------------------------------------------------------------------

def _lean_shift(spec: GaitSpec, s: np.ndarray, com: np.ndarray, ankle_a: np.ndarray, ankle_b: np.ndarray) -> float:
    """How far (m) the hip runs behind the COM path: half the difference between the largest
    reach backwards (to a foot behind the hip) and forwards, so both legs stretch alike, capped
    at what a LEAN_MAX forward torso lean can carry."""
    if spec.hip_lag is not None:
        return float(spec.hip_lag)
    dx = np.concatenate([com - ankle_a[:, 0], com - ankle_b[:, 0]])
    behind, ahead = float(dx.max()), float(-dx.min())
    cap = M.TORSO_MASS * M.TORSO_COM * math.sin(LEAN_MAX) / M.TOTAL_MASS
    return float(np.clip(0.5 * (behind - ahead), 0.0, cap))


def _design_samples(spec: GaitSpec, hip_height: float, count: int) -> StrideSamples:
    P = spec.stride_period
    s = np.arange(count) * (P / count)
    v = spec.step_length / spec.step_time
    ankle_a, ankle_b = _feet(s, spec)
    zmp = _zmp_plan(s, spec)
    com_height = hip_height + 0.25                   # first guess; refined below
    com = v * s + spectral.cart_table_com(zmp - v * s, P, com_height, M.GRAVITY)
    # hip path = the first COM path, moved back by the lean shift (the torso leans forward to
    # make it up) and by the mean COM offset of the legs with an upright torso
    shift = _lean_shift(spec, s, com, ankle_a, ankle_b)
    hip = np.stack([com - shift, np.full(count, hip_height)], 1)
    k = M.kinematics(_lower_body(hip, ankle_a, ankle_b))
    leg_offset = float(np.mean(M.total_com(k.coms)[:, 0] + ankle_a[:, 0] - hip[:, 0]))
    hip[:, 0] -= leg_offset
    theta = _lower_body(hip, ankle_a, ankle_b)
    root = _root_for_design(s, spec)
    root_x = np.where(root == "a", ankle_a[:, 0], ankle_b[:, 0])
    com_plan = com.copy()
    err = np.inf
    iterations = 0
    for iterations in range(1, ZMP_ITERATIONS + 1):
        theta[:, 5] = _torso_angle(theta, hip[:, 0], ankle_a, com_plan)
        k = M.kinematics(theta)
        com_height = float(np.mean(M.total_com(k.coms)[:, 1]))
        d1 = spectral.derivative(np.unwrap(theta, axis=0), P, 1)
        d2 = spectral.derivative(np.unwrap(theta, axis=0), P, 2)
        zmp_mb = multibody_zmp(theta, d1, d2, root_x, root)
        e = zmp_mb - zmp
        err = float(np.max(np.abs(e)))
        if err < ZMP_TOLERANCE:
            break
        com_plan = com_plan - spectral.cart_table_com(e, P, com_height, M.GRAVITY)
    return StrideSamples(s, theta, hip, ankle_a, ankle_b, zmp, com_plan, support_of(s, spec),
                         com_height, iterations, err)


def _max_extension(smp: StrideSamples) -> float:
    """Largest hip-ankle distance over the stride (m)."""
    return float(max(np.linalg.norm(smp.hip - smp.ankle_a, axis=1).max(),
                     np.linalg.norm(smp.hip - smp.ankle_b, axis=1).max()))


def _auto_hip_height(spec: GaitSpec, count: int) -> float:
    """Highest hip (<= HIP_HEIGHT_MAX) keeping hip-ankle distance <= EXTENSION_MAX * leg.

    First from the geometry of the cart-table COM path alone (the hip follows it), then
    corrected on the full design (the hip path also moves by the torso-upright offset)."""
    reach = EXTENSION_MAX * M.LEG_LENGTH
    P = spec.stride_period
    s = np.arange(count) * (P / count)
    v = spec.step_length / spec.step_time
    ankle_a, ankle_b = _feet(s, spec)
    zmp = _zmp_plan(s, spec)
    h = HIP_HEIGHT_MAX
    for _ in range(3):
        com = v * s + spectral.cart_table_com(zmp - v * s, P, h + 0.25, M.GRAVITY)
        hip_x = com - _lean_shift(spec, s, com, ankle_a, ankle_b)
        limit = np.inf
        for ankle in (ankle_a, ankle_b):
            dx = hip_x - ankle[:, 0]
            limit = min(limit, float(np.min(ankle[:, 1] + np.sqrt(np.maximum(reach ** 2 - dx ** 2, 0.0)))))
        h = min(HIP_HEIGHT_MAX, limit - 0.02)
    for _ in range(8):
        excess = _max_extension(_design_samples(spec, h, count)) - reach
        if excess <= 0:
            break
        h -= excess + 0.002
    return h


def design_gait(spec: GaitSpec, *, count: int = SAMPLES_PER_STRIDE, harmonics: int | None = None) -> GaitDesign:
    """Design one gait (see the module docstring). Returns the fitted gait with its metrics."""
    hip_height = spec.hip_height if spec.hip_height is not None else _auto_hip_height(spec, count)
    smp = _design_samples(spec, hip_height, count)
    P = spec.stride_period
    theta = np.unwrap(smp.theta, axis=0)
    shift = spec.ds_fraction * spec.step_time + 0.5 * (1 - spec.ds_fraction) * spec.step_time
    candidates = [harmonics] if harmonics is not None else list(range(8, HARMONICS_MAX + 1, 2))
    for harmonics in candidates:
        off, c, s_ = spectral.fourier_coefficients(theta, harmonics)
        c2, s2 = spectral.shift_coefficients(c, s_, P, shift)
        trial = GaitDesign(spec, off, c2, s2, shift, hip_height, smp)
        fit = _evaluate(off, c, s_, P, smp.s)[0]
        if (np.max(np.abs(fit - theta)) < FIT_TOLERANCE
                and _fitted_zmp_error(trial) < FIT_ZMP_TOLERANCE):
            break
    design = GaitDesign(spec, off, c2, s2, shift, hip_height, smp)
    design.metrics = evaluate_design(design)
    return design


def _evaluate(offset, cos, sin, period, t):
    """Fourier series value and first two derivatives at times t (N,): each (N, n)."""
    from cpg.motion import fourier_series

    f, f1, f2, _ = fourier_series(offset, cos, sin, 2 * np.pi / period, t)
    return f, f1, f2


def _fitted_zmp_error(design: GaitDesign, count: int = 1000) -> float:
    """max |multibody ZMP of the Fourier gait - planned ZMP| over a stride (m)."""
    P = design.period
    phi = np.arange(count) * (P / count)
    s = np.mod(phi + design.phase_shift, P)
    f, f1, f2 = _evaluate(design.offset, design.cos, design.sin, P, phi)
    a_ref, b_ref = _feet(s, design.spec)
    root = _root_for_design(s, design.spec)
    root_x = np.where(root == "a", a_ref[:, 0], b_ref[:, 0])
    return float(np.max(np.abs(multibody_zmp(f, f1, f2, root_x, root) - _zmp_plan(s, design.spec))))


def support_bounds(s: np.ndarray, spec: GaitSpec, ankle_a_x: np.ndarray, ankle_b_x: np.ndarray):
    """(min, max) of the support polygon along x at design times s: the supporting foot's sole,
    or from the rear heel to the front toe in double support."""
    sup = support_of(s, spec)
    ha, ta = M.foot_extent(ankle_a_x)
    hb, tb = M.foot_extent(ankle_b_x)
    lo = np.where(sup == "a", ha, np.where(sup == "b", hb, np.minimum(ha, hb)))
    hi = np.where(sup == "a", ta, np.where(sup == "b", tb, np.maximum(ta, tb)))
    return lo, hi


def evaluate_design(design: GaitDesign, count: int = 2000) -> dict:
    """Check the *fitted* gait: ZMP margin to the support polygon, joint-limit and speed margins,
    foot placement errors of the fit. Lengths m, angles deg."""
    spec, P = design.spec, design.period
    phi = np.arange(count) * (P / count)
    s = np.mod(phi + design.phase_shift, P)
    f, f1, f2 = _evaluate(design.offset, design.cos, design.sin, P, phi)
    a_ref, b_ref = _feet(s, spec)
    root = _root_for_design(s, spec)
    root_x = np.where(root == "a", a_ref[:, 0], b_ref[:, 0])
    zmp = multibody_zmp(f, f1, f2, root_x, root)
    lo, hi = support_bounds(s, spec, a_ref[:, 0], b_ref[:, 0])
    k = M.kinematics(f)
    kb = k.relative_to("b")
    # fitted feet positions from the root foot
    ankle_b_from_a = k.point("ankle_b") + a_ref
    ankle_a_from_b = kb.point("ankle_a") + b_ref
    other = np.where((root == "a")[:, None], ankle_b_from_a, ankle_a_from_b)
    other_ref = np.where((root == "a")[:, None], b_ref, a_ref)
    lim_lo, lim_hi = np.radians(M.LOWER_DEG), np.radians(M.UPPER_DEG)
    vmax = math.radians(M.MAX_VELOCITY_DEG)
    margin_pos = np.degrees(np.minimum(f - lim_lo, lim_hi - f).min(axis=0))
    return {
        "zmp_margin_min": float(np.min(np.minimum(zmp - lo, hi - zmp))),
        "zmp_plan_error_max": float(np.max(np.abs(zmp - _zmp_plan(s, spec)))),
        "position_margin_deg": [round(float(x), 2) for x in margin_pos],
        "position_margin_deg_min": float(margin_pos.min()),
        "max_speed_deg_s": [round(float(x), 1) for x in np.degrees(np.abs(f1).max(axis=0))],
        "speed_ratio_max": float(np.abs(f1).max() / vmax),
        "t_min": float(P * np.abs(f1).max() / vmax),
        "foot_placement_error_max": float(np.max(np.linalg.norm(other - other_ref, axis=1))),
        "harmonics": int(design.cos.shape[1]),
        "hip_height": float(design.hip_height),
        "com_height": float(design.samples.com_height),
        "zmp_iterations": int(design.samples.zmp_iterations),
        "torso_range_deg": [round(float(np.degrees(f[:, 5].min())), 2), round(float(np.degrees(f[:, 5].max())), 2)],
        "swing_clearance": float(spec.swing_clearance),
        "ds_fraction": float(spec.ds_fraction),
    }


# -- standing ----------------------------------------------------------------------------------

def standing_posture(hip_height: float, torso_angle: float = math.pi / 2) -> np.ndarray:
    """Both ankles at x = 0 (side by side), knees forward, the torso at `torso_angle` (rad) and
    the hip placed so that the COM is above the middle of the soles (the static ZMP is there).
    Returns theta (6,) rad."""
    from scipy.optimize import brentq

    ankle = np.zeros((1, 2))

    def posture(hip_x: float) -> np.ndarray:
        th = _lower_body(np.array([[hip_x, hip_height]]), ankle, ankle)
        th[0, 5] = torso_angle
        return th

    def com_error(hip_x: float) -> float:
        return float(M.total_com(M.kinematics(posture(hip_x)).coms)[0, 0] - M.FOOT_COM)

    return posture(brentq(com_error, -0.3, 0.3))[0]
