"""The design's references over one stride, at design times s in [0, 2 T): the swing ankles' paths,
the planned ZMP, which foot supports (and the support polygon), and the foot the design stands on.
"""

from __future__ import annotations

import numpy as np

from experiments.biped import model as M
from experiments.biped.gait.spec import GaitSpec

SWING_RAMP = 0.15             # share of the swing spent speeding up (and slowing down)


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


def _root_for_design(s: np.ndarray, spec: GaitSpec) -> np.ndarray:
    """A foot on the ground at each design instant (A until mid double support, then B)."""
    T, b = spec.step_time, spec.ds_fraction
    s = np.mod(s, 2 * T)
    return np.where((s >= b * T / 2) & (s < T + b * T / 2), "a", "b")


def support_bounds(s: np.ndarray, spec: GaitSpec, ankle_a_x: np.ndarray,
                   ankle_b_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of the support polygon along x at design times s: the supporting foot's sole,
    or from the rear heel to the front toe in double support."""
    sup = support_of(s, spec)
    ha, ta = M.foot_extent(ankle_a_x)
    hb, tb = M.foot_extent(ankle_b_x)
    lo = np.where(sup == "a", ha, np.where(sup == "b", hb, np.minimum(ha, hb)))
    hi = np.where(sup == "a", ta, np.where(sup == "b", tb, np.maximum(ta, tb)))
    return lo, hi
