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

Modules: `spec` (`GaitSpec`, the paper's gaits), `paths` (feet, ZMP plan, support along a stride),
`body` (leg IK, torso angle, multibody ZMP, standing posture), `design` (`design_gait`,
`evaluate_design`).
"""

from experiments.biped.gait.body import leg_ik, multibody_zmp, standing_posture
from experiments.biped.gait.design import (EXTENSION_MAX, FIT_TOLERANCE, FIT_ZMP_TOLERANCE, HARMONICS_MAX,
                                           HIP_HEIGHT_MAX, LEAN_MAX, SAMPLES_PER_STRIDE, ZMP_ITERATIONS,
                                           ZMP_TOLERANCE, GaitDesign, StrideSamples, design_gait,
                                           evaluate_design)
from experiments.biped.gait.paths import SWING_RAMP, support_bounds, support_of
from experiments.biped.gait.spec import PAPER_GAITS, STANDING_NAME, GaitSpec

__all__ = [
    "EXTENSION_MAX", "FIT_TOLERANCE", "FIT_ZMP_TOLERANCE", "HARMONICS_MAX", "HIP_HEIGHT_MAX", "LEAN_MAX",
    "PAPER_GAITS", "SAMPLES_PER_STRIDE", "STANDING_NAME", "SWING_RAMP", "ZMP_ITERATIONS", "ZMP_TOLERANCE",
    "GaitDesign", "GaitSpec", "StrideSamples", "design_gait", "evaluate_design", "leg_ik", "multibody_zmp",
    "standing_posture", "support_bounds", "support_of",
]
