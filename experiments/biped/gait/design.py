"""The design itself (steps 1-7 of `experiments.biped.gait`): sample the stride, iterate the COM path
until the multibody ZMP follows the plan, pick the hip height, fit the joints with the fewest
harmonics that keep the fit and its ZMP within tolerance, and check the fitted gait.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from experiments.biped import model as M
from experiments.biped import spectral
from experiments.biped.gait.body import _lower_body, _torso_angle, multibody_zmp
from experiments.biped.gait.paths import _feet, _root_for_design, _zmp_plan, support_bounds, support_of
from experiments.biped.gait.spec import GaitSpec

if TYPE_CHECKING:
    from cpg import FourierMotion

SAMPLES_PER_STRIDE = 1024
EXTENSION_MAX = 0.98          # hip-ankle distance at most this fraction of the leg length
HIP_HEIGHT_MAX = 0.80         # m, the preferred (highest) hip height
ZMP_ITERATIONS = 30
ZMP_TOLERANCE = 1e-3          # m
FIT_TOLERANCE = math.radians(0.05)  # largest joint-angle error of the Fourier fit
FIT_ZMP_TOLERANCE = 0.005     # m, largest multibody-ZMP change the fit may cause
HARMONICS_MAX = 60
LEAN_MAX = math.radians(12.0)  # largest mean forward torso lean the design may use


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

    def motion(self) -> FourierMotion:
        """The `cpg.FourierMotion` (nominal period = stride period 2 T)."""
        from cpg import FourierMotion

        return FourierMotion(offset=self.offset, cos=self.cos, sin=self.sin, period=self.period, name=self.name)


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
    """Design one gait (see `experiments.biped.gait`). Returns the fitted gait with its metrics."""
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
