"""The biped's posture from the design's paths: knee-forward leg IK, the lower body's joint angles,
the torso angle that puts the whole-body COM on a path, the paper's multibody ZMP of joint samples,
and the standing posture.
"""

from __future__ import annotations

import math

import numpy as np

from experiments.biped import model as M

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
