"""Which foot supports the biped, replayed from a joint trajectory, and the ZMP against it.

The CPG outputs joint angles only; the robot's place in the world follows from the feet. The
replay keeps one *root* foot fixed on the ground (flat, at y = 0) and places the body from it.
The other foot supports too (double support: the polygon runs from the rear heel to the front
toe; otherwise it is the root's sole) while its sole is within CONTACT_TOLERANCE of the ground or
below it, or within HOVER_TOLERANCE and still relative to the root (slower than CONTACT_SPEED,
accelerating less than CONTACT_ACCELERATION). The root hands over at lift-off, not at
touch-down: once the other foot has been lifted above ARM_HEIGHT and has come to rest on the
ground, the first relative motion between the feet is the root lifting (the gait alternates),
so the foot that stood still becomes the root; its world x comes from the kinematics, so
nothing jumps. A lifted foot that ends up more than LOWEST_FOOT below the root's sole (a
landing that slides or presses into the ground, as CPG transients can make) takes the support
at once: the lower foot is the one standing.

All lengths in m. The ZMP is the paper's point-mass formula over the seven link COMs, from the
joint positions, rates and accelerations with the root ankle fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from experiments.biped import model as M

CONTACT_TOLERANCE = 0.002   # m: a sole this close to the ground (or below it) touches it, whatever it does
HOVER_TOLERANCE = 0.008     # m: a sole this close that stands still relative to the root is on it too
                            # (the CPG's error after a switch leaves a landed foot a few mm up)
CONTACT_SPEED = 0.04        # m/s: "still": slower than this (fitted gaits in double support: < 3 mm/s)
CONTACT_ACCELERATION = 0.5  # m/s^2: and accelerating less than this (fitted gaits: < 0.25 m/s^2)
ARM_HEIGHT = 0.01           # m: a foot must rise this high before it may take over the support
LOWEST_FOOT = 0.005         # m: a foot this far below the root's sole is the one on the ground


@dataclass
class SupportReplay:
    """Per-sample results of `replay` (N samples).

    Attributes:
        root: (N,) 'a' or 'b', the foot fixed on the ground.
        root_x: (N,) world x of the root ankle (m).
        double: (N,) bool, the other sole is on the ground too.
        support_min, support_max: (N,) support polygon along x (m).
        zmp_x: (N,) ZMP along x (m).
        other_height: (N,) lowest point of the other sole above the ground (m; < 0 = below).
        coms: (N, 7, 2) world link COMs (m).
        points: (N, P, 2) world named points (model.POINT_NAMES).
        switches: indices where the root changed.
    """

    root: np.ndarray
    root_x: np.ndarray
    double: np.ndarray
    support_min: np.ndarray
    support_max: np.ndarray
    zmp_x: np.ndarray
    other_height: np.ndarray
    coms: np.ndarray
    points: np.ndarray
    switches: list

    @property
    def zmp_margin(self) -> np.ndarray:
        """(N,) signed distance of the ZMP to the nearer polygon edge (m; > 0 = inside)."""
        return np.minimum(self.zmp_x - self.support_min, self.support_max - self.zmp_x)


def replay(theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, *, root: str = "a",
           root_x: float = 0.0) -> SupportReplay:
    """Replay the support of a sampled joint trajectory (see the module docstring).

    Args:
        theta, dtheta, ddtheta: (N, 6) rad, rad/s, rad/s^2, JOINT_NAMES order, in time order.
        root: foot on the ground at the first sample; root_x its ankle's world x (m).
    """
    k = M.kinematics(theta, dtheta, ddtheta)
    kb = k.relative_to("b")
    ia, ib = M.POINT_NAMES.index("ankle_a"), M.POINT_NAMES.index("ankle_b")
    ih, it = M.POINT_NAMES.index("heel_b"), M.POINT_NAMES.index("toe_b")
    # lowest sole point of B seen from A, of A seen from B (foot A is flat: its ankle)
    b_low = np.minimum(np.minimum(k.points[:, ib, 1], k.points[:, ih, 1]), k.points[:, it, 1])
    a_low_from_b = kb.points[:, ia, 1]
    r_ab = k.points[:, ib, 0]                 # ankle B x relative to ankle A
    b_speed = np.linalg.norm(k.points_d[:, ib], axis=1)
    a_speed = np.linalg.norm(kb.points_d[:, ia], axis=1)
    # a foot resting on the ground: slow and not accelerating relative to the root (else the
    # first milliseconds of a lift-off, which start from rest, go unseen)
    b_still = (b_speed <= CONTACT_SPEED) & (np.linalg.norm(k.points_dd[:, ib], axis=1) <= CONTACT_ACCELERATION)
    a_still = (a_speed <= CONTACT_SPEED) & (np.linalg.norm(kb.points_dd[:, ia], axis=1) <= CONTACT_ACCELERATION)

    n = theta.shape[0]
    roots = np.empty(n, dtype="<U1")
    rx = np.empty(n)
    double = np.zeros(n, dtype=bool)
    other_h = np.empty(n)
    armed = False           # the other foot has been lifted since it was last the root
    settled = False         # ... and has come to rest on the ground since
    cur, cur_x = root, float(root_x)
    switches = []

    def other_of(i: int, foot: str, x: float):
        if foot == "a":
            return b_low[i], b_still[i], "b", x + r_ab[i]
        return a_low_from_b[i], a_still[i], "a", x - r_ab[i]

    def supports(h: float, still: bool) -> bool:
        return h <= CONTACT_TOLERANCE or (h <= HOVER_TOLERANCE and still)

    for i in range(n):
        h, still, other, other_x = other_of(i, cur, cur_x)
        if h > ARM_HEIGHT:
            armed, settled = True, False
        elif armed and h < -LOWEST_FOOT or (settled and not still):
            # the other foot is the lower one, or the first relative motion after it came to
            # rest on the ground: the root is the one leaving it
            cur, cur_x = other, float(other_x)
            armed = settled = False
            switches.append(i)
            h, still, _, _ = other_of(i, cur, cur_x)
        elif armed and still and supports(h, still):
            settled = True
        roots[i], rx[i], other_h[i], double[i] = cur, cur_x, h, supports(h, still)
    is_b = (roots == "b")
    sel = is_b[:, None, None]
    shift = np.stack([rx, np.zeros(n)], 1)[:, None, :]
    coms = np.where(sel, kb.coms, k.coms) + shift
    coms_dd = np.where(sel, kb.coms_dd, k.coms_dd)
    points = np.where(sel, kb.points, k.points) + shift
    zmp = M.zmp_x(coms, coms_dd)
    ax, bx = points[:, ia, 0], points[:, ib, 0]
    root_ankle = np.where(is_b, bx, ax)
    other_ankle = np.where(is_b, ax, bx)
    lo, hi = root_ankle - M.HEEL_LENGTH, root_ankle + M.TOE_LENGTH
    lo = np.where(double, np.minimum(lo, other_ankle - M.HEEL_LENGTH), lo)
    hi = np.where(double, np.maximum(hi, other_ankle + M.TOE_LENGTH), hi)
    return SupportReplay(roots, rx, double, lo, hi, zmp, other_h, coms, points, switches)


def torques(theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, roots: np.ndarray) -> np.ndarray:
    """(N, 6) joint torques (N m) by Pinocchio RNEA with the root foot welded to the ground
    (order: root ankle, knee, hip, other hip, knee, ankle)."""
    chains = {"a": M.build_chain("a"), "b": M.build_chain("b")}
    out = np.empty((theta.shape[0], 6))
    for i in range(theta.shape[0]):
        out[i] = chains[str(roots[i])].torques(theta[i], dtheta[i], ddtheta[i])
    return out
