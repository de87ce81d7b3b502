"""The seven-link planar biped: parameters, joint-angle convention, kinematics, ZMP, dynamics.

Plane and angles. x points in the walking direction, y up (m). Every angle is measured
counter-clockwise from +x (rad). The legs are called A and B; the coordinates are
*stride-periodic* (A and B keep their names through every step, whichever foot supports):

    theta1  direction of shank A, ankle A -> knee A            (90 deg = upright)
    theta2  direction of thigh A, knee A -> hip                (90 deg = upright)
    theta3  hip angle from thigh A to thigh B: direction of thigh B (hip -> knee B) minus
            theta2                                             (180 deg = thighs aligned)
    theta4  direction of shank B, knee B -> ankle B            (270 deg = hanging down)
    theta5  pitch of foot B: direction of its sole normal      (90 deg = sole parallel to ground)
    theta0  direction of the torso, hip -> head                (90 deg = upright)

The order [theta1, theta2, theta3, theta4, theta5, theta0] is the CPG's and the CSV's. With the
paper's bounds (lower [0, 0, 90, 180, 0, 60] deg, upper [180, 180, 270, 360, 180, 120] deg) the
standing posture sits at the centre of every range but theta0's, each shank/thigh may turn
+-90 deg from its standing direction and the torso +-30 deg.

Feet. Each foot is a sole segment of b1 + b2 = 0.305 m (b1 = 0.075 m heel to ankle, b2 =
0.230 m ankle to toe), the ankle on the sole line (ankle height 0). The gaits keep both soles
parallel to the ground (flat-foot walking): a foot on the ground is flat by contact, a swinging
foot is flat by design. So foot A's pitch is not a coordinate (it is 0, sole forward along +x)
and theta5 is 90 deg in every library motion; it stays a CPG output so a gait with foot pitch
could be added without changing the coordinate set.

Masses and lengths are the paper's (72 kg in all); centres of mass and inertias are ours:
every leg link and the torso is a uniform rod (COM at its midpoint, inertia m l^2 / 12), the
foot's COM is at the middle of its sole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

GRAVITY = 9.81  # m/s^2

SHANK_LENGTH = 0.4428   # l1 = l3 (m)
THIGH_LENGTH = 0.441    # l2 = l4 (m)
TORSO_LENGTH = 0.846    # l0 (m)
HEEL_LENGTH = 0.075     # b1, heel to ankle (m), ours
TOE_LENGTH = 0.230      # b2, ankle to toe (m), ours; b1 + b2 = 0.305 m (paper)
LEG_LENGTH = SHANK_LENGTH + THIGH_LENGTH

SHANK_MASS = 3.72
THIGH_MASS = 8.0
TORSO_MASS = 46.24
FOOT_MASS = 1.16

SHANK_COM = 0.5 * SHANK_LENGTH   # midpoint (m)
THIGH_COM = 0.5 * THIGH_LENGTH   # midpoint (m); the legs are uniform rods, so either end
TORSO_COM = 0.5 * TORSO_LENGTH   # above the hip along the torso (m)
FOOT_COM = 0.5 * (TOE_LENGTH - HEEL_LENGTH)  # ahead of the ankle along the sole (m)

JOINT_NAMES: tuple[str, ...] = ("theta1", "theta2", "theta3", "theta4", "theta5", "theta0")
LOWER_DEG = (0.0, 0.0, 90.0, 180.0, 0.0, 60.0)
UPPER_DEG = (180.0, 180.0, 270.0, 360.0, 180.0, 120.0)
MAX_VELOCITY_DEG = 180.0

#: the seven links, in the order of every (..., 7, 2) array below
LINK_NAMES: tuple[str, ...] = ("foot_a", "shank_a", "thigh_a", "torso", "thigh_b", "shank_b", "foot_b")
LINK_MASSES = np.array([FOOT_MASS, SHANK_MASS, THIGH_MASS, TORSO_MASS, THIGH_MASS, SHANK_MASS, FOOT_MASS])
TOTAL_MASS = float(LINK_MASSES.sum())

Foot = Literal["a", "b"]

# absolute link directions alpha = ALPHA_MAP @ theta + ALPHA_OFFSET, in the order
# [shank A (ankle->knee), thigh A (knee->hip), torso (hip->head), thigh B (hip->knee),
#  shank B (knee->ankle), foot B sole forward]
ALPHA_MAP = np.array([
    [1, 0, 0, 0, 0, 0],
    [0, 1, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 1],
    [0, 1, 1, 0, 0, 0],
    [0, 0, 0, 1, 0, 0],
    [0, 0, 0, 0, 1, 0],
], dtype=float)
ALPHA_OFFSET = np.array([0, 0, 0, 0, 0, -math.pi / 2])

_ls, _lt = SHANK_LENGTH, THIGH_LENGTH
# point = POINT_MAP @ [unit vectors of the six directions], relative to ankle A
_POINTS = {
    "ankle_a": [0, 0, 0, 0, 0, 0],
    "knee_a": [_ls, 0, 0, 0, 0, 0],
    "hip": [_ls, _lt, 0, 0, 0, 0],
    "head": [_ls, _lt, TORSO_LENGTH, 0, 0, 0],
    "knee_b": [_ls, _lt, 0, _lt, 0, 0],
    "ankle_b": [_ls, _lt, 0, _lt, _ls, 0],
    "heel_b": [_ls, _lt, 0, _lt, _ls, -HEEL_LENGTH],
    "toe_b": [_ls, _lt, 0, _lt, _ls, TOE_LENGTH],
}
POINT_NAMES = tuple(_POINTS)
POINT_MAP = np.array([_POINTS[k] for k in POINT_NAMES])
# link COMs relative to ankle A; foot A adds the constant (FOOT_COM, 0)
COM_MAP = np.array([
    [0, 0, 0, 0, 0, 0],                      # foot A (plus FOOT_COM along +x)
    [SHANK_COM, 0, 0, 0, 0, 0],
    [_ls, THIGH_COM, 0, 0, 0, 0],
    [_ls, _lt, TORSO_COM, 0, 0, 0],
    [_ls, _lt, 0, THIGH_COM, 0, 0],
    [_ls, _lt, 0, _lt, SHANK_COM, 0],
    [_ls, _lt, 0, _lt, _ls, FOOT_COM],
])
COM_CONST = np.zeros((7, 2))
COM_CONST[0, 0] = FOOT_COM


def joint_limits():
    """The paper's CPG bounds as a `cpg.JointLimits` (rad, rad/s), joint order JOINT_NAMES."""
    from cpg import JointLimits

    return JointLimits(lower=np.radians(LOWER_DEG), upper=np.radians(UPPER_DEG),
                       max_velocity=np.full(6, math.radians(MAX_VELOCITY_DEG)))


def standing_reference() -> np.ndarray:
    """All links vertical, soles flat: the centre of every range (rad), shape (6,)."""
    return np.radians([90.0, 90.0, 180.0, 270.0, 90.0, 90.0])


@dataclass(frozen=True)
class Kinematics:
    """Planar kinematics of many samples, relative to ankle A (root-independent geometry).

    Attributes (N samples):
        points, points_d, points_dd: (N, len(POINT_NAMES), 2) positions (m), velocities (m/s) and
            accelerations (m/s^2) of the named points, ankle A fixed at the origin.
        coms, coms_d, coms_dd: (N, 7, 2) the same for the link centres of mass (LINK_NAMES order).
    """

    points: np.ndarray
    points_d: np.ndarray
    points_dd: np.ndarray
    coms: np.ndarray
    coms_d: np.ndarray
    coms_dd: np.ndarray

    def point(self, name: str, order: int = 0) -> np.ndarray:
        """(N, 2) position (order 0), velocity (1) or acceleration (2) of a named point."""
        arr = (self.points, self.points_d, self.points_dd)[order]
        return arr[:, POINT_NAMES.index(name)]

    def relative_to(self, foot: Foot) -> "Kinematics":
        """The same motion with the ankle of `foot` fixed at the origin instead of ankle A."""
        if foot == "a":
            return self
        if foot != "b":
            raise ValueError(f"foot is {foot!r}; allowed: 'a', 'b'")
        i = POINT_NAMES.index("ankle_b")
        shift = [(self.points[:, i:i + 1]), (self.points_d[:, i:i + 1]), (self.points_dd[:, i:i + 1])]
        return Kinematics(self.points - shift[0], self.points_d - shift[1], self.points_dd - shift[2],
                          self.coms - shift[0], self.coms_d - shift[1], self.coms_dd - shift[2])


def kinematics(theta, dtheta=None, ddtheta=None) -> Kinematics:
    """Positions, velocities and accelerations of the named points and link COMs.

    Args:
        theta, dtheta, ddtheta: (N, 6) or (6,) joint angles (rad), rates (rad/s) and
            accelerations (rad/s^2) in JOINT_NAMES order; rates default to 0.
    Returns:
        `Kinematics` with ankle A at the origin (foot A flat), arrays (N, ., 2).
    """
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    dtheta = np.zeros_like(theta) if dtheta is None else np.atleast_2d(np.asarray(dtheta, dtype=float))
    ddtheta = np.zeros_like(theta) if ddtheta is None else np.atleast_2d(np.asarray(ddtheta, dtype=float))
    if theta.shape[-1] != 6 or dtheta.shape != theta.shape or ddtheta.shape != theta.shape:
        raise ValueError(f"theta, dtheta, ddtheta must be (N, 6) of one shape; got {theta.shape}, "
                         f"{dtheta.shape}, {ddtheta.shape}")
    alpha = theta @ ALPHA_MAP.T + ALPHA_OFFSET
    da = dtheta @ ALPHA_MAP.T
    dda = ddtheta @ ALPHA_MAP.T
    c, s = np.cos(alpha), np.sin(alpha)
    e = np.stack([c, s], axis=-1)                      # (N, 6, 2) unit vectors
    en = np.stack([-s, c], axis=-1)                    # their +90 deg normals
    e_d = da[..., None] * en
    e_dd = dda[..., None] * en - (da ** 2)[..., None] * e
    pts = [np.einsum("pj,njd->npd", POINT_MAP, x) for x in (e, e_d, e_dd)]
    coms = [np.einsum("pj,njd->npd", COM_MAP, x) for x in (e, e_d, e_dd)]
    coms[0] = coms[0] + COM_CONST
    return Kinematics(pts[0], pts[1], pts[2], coms[0], coms[1], coms[2])


def zmp_x(coms: np.ndarray, coms_dd: np.ndarray) -> np.ndarray:
    """The paper's ZMP along x (point masses at the link COMs, ground at y = 0).

        zmp_x = sum m_i ((ydd_i + g) x_i - xdd_i y_i) / sum m_i (ydd_i + g)

    Args:
        coms, coms_dd: (N, 7, 2) link COM positions (m, world frame, y above the ground) and
            accelerations (m/s^2).
    Returns: (N,) zmp_x (m).
    """
    x, y = coms[..., 0], coms[..., 1]
    ax, ay = coms_dd[..., 0], coms_dd[..., 1]
    num = (LINK_MASSES * ((ay + GRAVITY) * x - ax * y)).sum(axis=-1)
    den = (LINK_MASSES * (ay + GRAVITY)).sum(axis=-1)
    return num / den


def total_com(coms: np.ndarray) -> np.ndarray:
    """(N, 2) whole-body centre of mass (m) from (N, 7, 2) link COMs."""
    return np.einsum("l,nld->nd", LINK_MASSES, coms) / TOTAL_MASS


def foot_extent(ankle_x) -> tuple[np.ndarray, np.ndarray]:
    """(heel x, toe x) of a flat foot whose ankle is at ankle_x (m)."""
    ankle_x = np.asarray(ankle_x, dtype=float)
    return ankle_x - HEEL_LENGTH, ankle_x + TOE_LENGTH


# -- Pinocchio chains (inverse dynamics with the support foot on the ground) ------------------

@dataclass(frozen=True)
class Chain:
    """A fixed-base Pinocchio model rooted at the ankle of the support foot.

    The tree is support ankle -> support knee -> support hip (torso) -> other hip -> other
    knee -> other ankle, so the six joint torques are the physical ankle, knee and hip motors.
    `q_map @ theta + q_offset` gives the Pinocchio configuration (6,) from theta (6,), and the
    same matrix maps rates and accelerations.
    """

    support: Foot
    model: object
    data: object
    q_map: np.ndarray
    q_offset: np.ndarray
    joint_names: tuple[str, ...]

    def configuration(self, theta, dtheta=None, ddtheta=None):
        """(q, v, a) Pinocchio vectors (6,) from theta, dtheta, ddtheta (6,)."""
        theta = np.asarray(theta, dtype=float)
        q = self.q_map @ theta + self.q_offset
        v = np.zeros(6) if dtheta is None else self.q_map @ np.asarray(dtheta, dtype=float)
        a = np.zeros(6) if ddtheta is None else self.q_map @ np.asarray(ddtheta, dtype=float)
        return q, v, a

    def torques(self, theta, dtheta, ddtheta) -> np.ndarray:
        """(6,) joint torques (N m) by RNEA, support foot welded to the ground, order joint_names.

        In double support the whole ground reaction is taken through the support foot (the load
        split between the feet is not modelled)."""
        import pinocchio as pin

        q, v, a = self.configuration(theta, dtheta, ddtheta)
        return np.array(pin.rnea(self.model, self.data, q, v, a))

    def joint_positions(self, theta) -> np.ndarray:
        """(7, 2) positions (m) of [support ankle, its knee, hip, hip, other knee, other ankle,
        other toe] relative to the support ankle, from Pinocchio's forward kinematics."""
        import pinocchio as pin

        q, _, _ = self.configuration(theta)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        out = [np.array(self.data.oMi[j].translation[:2]) for j in range(1, 7)]
        out.append(np.array(self.data.oMf[self.model.getFrameId("toe")].translation[:2]))
        return np.array(out)

    def coms(self, theta) -> np.ndarray:
        """(7, 2) link COMs (m) in LINK_NAMES order relative to the support ankle (Pinocchio)."""
        import pinocchio as pin

        q, _, _ = self.configuration(theta)
        pin.forwardKinematics(self.model, self.data, q)
        # body of joint j carries one link: its COM is oMi[j] * lever
        by_joint = {}
        for j in range(1, 7):
            m = self.data.oMi[j]
            by_joint[j] = np.array((m.rotation @ self.model.inertias[j].lever + m.translation)[:2])
        support_foot = np.array([FOOT_COM, 0.0])
        if self.support == "a":
            order = [support_foot, by_joint[1], by_joint[2], by_joint[3], by_joint[4], by_joint[5], by_joint[6]]
        else:
            order = [by_joint[6], by_joint[5], by_joint[4], by_joint[3], by_joint[2], by_joint[1], support_foot]
        return np.array(order)

    def total_com(self, theta) -> np.ndarray:
        """(2,) whole-body COM (m) relative to the support ankle: Pinocchio's COM of the six moving
        bodies combined with the fixed support foot."""
        import pinocchio as pin

        q, _, _ = self.configuration(theta)
        c = np.array(pin.centerOfMass(self.model, self.data, q)[:2])
        moving = TOTAL_MASS - FOOT_MASS
        return (moving * c + FOOT_MASS * np.array([FOOT_COM, 0.0])) / TOTAL_MASS


def _rod(mass: float, length: float, com: tuple[float, float]):
    import pinocchio as pin

    izz = mass * length ** 2 / 12.0
    inertia = np.diag([1e-4, izz, izz])  # the y/z moments of a rod along x; ixx tiny but positive
    return pin.Inertia(mass, np.array([com[0], com[1], 0.0]), inertia)


def build_chain(support: Foot) -> Chain:
    """The Pinocchio model with `support`'s foot welded to the ground at the origin (planar, all
    joints revolute about z, gravity -9.81 m/s^2 along y)."""
    import pinocchio as pin

    if support not in ("a", "b"):
        raise ValueError(f"support is {support!r}; allowed: 'a', 'b'")
    model = pin.Model()
    model.gravity.linear = np.array([0.0, -GRAVITY, 0.0])
    joint = pin.JointModelRZ()
    at = lambda x: pin.SE3(np.eye(3), np.array([x, 0.0, 0.0]))  # noqa: E731
    other = "b" if support == "a" else "a"
    j1 = model.addJoint(0, joint, at(0.0), f"ankle_{support}")
    model.appendBodyToJoint(j1, _rod(SHANK_MASS, SHANK_LENGTH, (SHANK_COM, 0.0)), pin.SE3.Identity())
    j2 = model.addJoint(j1, joint, at(SHANK_LENGTH), f"knee_{support}")
    model.appendBodyToJoint(j2, _rod(THIGH_MASS, THIGH_LENGTH, (THIGH_COM, 0.0)), pin.SE3.Identity())
    j3 = model.addJoint(j2, joint, at(THIGH_LENGTH), f"hip_{support}")
    model.appendBodyToJoint(j3, _rod(TORSO_MASS, TORSO_LENGTH, (TORSO_COM, 0.0)), pin.SE3.Identity())
    j4 = model.addJoint(j3, joint, at(0.0), f"hip_{other}")
    model.appendBodyToJoint(j4, _rod(THIGH_MASS, THIGH_LENGTH, (THIGH_COM, 0.0)), pin.SE3.Identity())
    j5 = model.addJoint(j4, joint, at(THIGH_LENGTH), f"knee_{other}")
    model.appendBodyToJoint(j5, _rod(SHANK_MASS, SHANK_LENGTH, (SHANK_COM, 0.0)), pin.SE3.Identity())
    j6 = model.addJoint(j5, joint, at(SHANK_LENGTH), f"ankle_{other}")
    model.appendBodyToJoint(j6, _rod(FOOT_MASS, HEEL_LENGTH + TOE_LENGTH, (FOOT_COM, 0.0)), pin.SE3.Identity())
    model.addFrame(pin.Frame("toe", j6, at(TOE_LENGTH), pin.FrameType.OP_FRAME))
    pi = math.pi
    if support == "a":
        # alpha: shank A = t1, thigh A = t2, torso = t0, thigh B = t2 + t3, shank B = t4,
        # foot B forward = t5 - pi/2
        q_map = np.array([
            [1, 0, 0, 0, 0, 0],      # ankle A: shank A direction
            [-1, 1, 0, 0, 0, 0],     # knee A: t2 - t1
            [0, -1, 0, 0, 0, 1],     # hip A (torso rel. thigh A): t0 - t2
            [0, 1, 1, 0, 0, -1],     # hip B (thigh B rel. torso): t2 + t3 - t0
            [0, -1, -1, 1, 0, 0],    # knee B: t4 - t2 - t3
            [0, 0, 0, -1, 1, 0],     # ankle B: t5 - pi/2 - t4
        ], dtype=float)
        q_offset = np.array([0, 0, 0, 0, 0, -pi / 2])
    else:
        # up the chain from ankle B: shank B (ankle->knee) = t4 - pi, thigh B (knee->hip) =
        # t2 + t3 - pi, torso = t0, thigh A (hip->knee) = t2 + pi, shank A (knee->ankle) = t1 + pi,
        # foot A forward = 0
        q_map = np.array([
            [0, 0, 0, 1, 0, 0],      # ankle B
            [0, 1, 1, -1, 0, 0],     # knee B: t2 + t3 - t4
            [0, -1, -1, 0, 0, 1],    # hip B: t0 - t2 - t3 + pi
            [0, 1, 0, 0, 0, -1],     # hip A: t2 + pi - t0
            [1, -1, 0, 0, 0, 0],     # knee A: t1 - t2
            [-1, 0, 0, 0, 0, 0],     # ankle A: -t1 - pi
        ], dtype=float)
        q_offset = np.array([-pi, 0, pi, pi, 0, -pi])
    names = tuple(model.names[1:])
    return Chain(support, model, model.createData(), q_map, q_offset, names)
