"""Fourier fit of a closed joint loop, with the number of harmonics chosen by an end-effector tolerance.

Joint samples q_j = q(tau_j), tau_j = j P / N (j = 0..N-1) over one period P give the discrete
Fourier coefficients exactly (`numpy.fft.rfft`). Truncating at m harmonics gives the series

    f_i(tau) = offset_i + sum_{k=1..m} cos[i,k-1] cos(2 pi k tau/P) + sin[i,k-1] sin(2 pi k tau/P)

(the `cpg.FourierMotion` convention). `fit_loop` picks the smallest m whose end-effector path,
checked on a grid `OVERSAMPLE` times finer than the samples (so between them too), stays within
the tolerance of the desired path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pinocchio as pin

from cpg import FourierMotion
from motions.robots import Robot

#: The fit error is checked on a grid this many times finer than the IK samples.
OVERSAMPLE = 4


def fourier_coefficients(qs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coefficients of equally spaced samples qs (N, n) over one period.

    Returns offset (n,), cos (n, N//2 - 1 ... ) and sin (n, ...) up to the highest harmonic below
    the Nyquist one (k < N/2), so the series through these coefficients interpolates the samples
    whenever they hold no Nyquist content.
    """
    qs = np.asarray(qs, dtype=np.float64)
    N = qs.shape[0]
    c = np.fft.rfft(qs, axis=0) / N                    # (N//2 + 1, n)
    top = (N - 1) // 2                                 # highest harmonic strictly below Nyquist
    offset = c[0].real.copy()
    cos = 2.0 * c[1 : top + 1].real.T                  # (n, top)
    sin = -2.0 * c[1 : top + 1].imag.T
    return offset, cos, sin


@dataclass
class FitResult:
    """The chosen fit.

    Attributes:
        motion: the fitted cpg FourierMotion (nominal period P).
        harmonics: m.
        position_error: max end-effector distance (m) to the desired path on the fine grid.
        orientation_error: max tool rotation error (rad) on the fine grid.
        errors: position error (m) for every m tried, index m-1 (for an m that failed, the error
            found before its check stopped: above the tolerance, at most the whole grid's).
    """

    motion: FourierMotion
    harmonics: int
    position_error: float
    orientation_error: float
    errors: list[float]


#: The fine grid is checked this many points at a time; a fit already beyond the tolerance
#: stops at the end of the chunk (`ee_errors(stop_above=...)`).
CHUNK = 128


def rotation_angles(rotations: np.ndarray) -> np.ndarray:
    """Angles (rad) of rotation matrices (M, 3, 3): |log3(R)|, by atan2 (accurate near 0 and pi)."""
    axial = np.stack([rotations[:, 2, 1] - rotations[:, 1, 2], rotations[:, 0, 2] - rotations[:, 2, 0],
                      rotations[:, 1, 0] - rotations[:, 0, 1]], axis=1)
    trace = rotations[:, 0, 0] + rotations[:, 1, 1] + rotations[:, 2, 2]
    return np.arctan2(0.5 * np.linalg.norm(axial, axis=1), 0.5 * (trace - 1.0))


def ee_errors(robot: Robot, motion: FourierMotion, desired: Callable[[np.ndarray], np.ndarray], rotation: np.ndarray,
              count: int, stop_above: float | None = None) -> tuple[float, float]:
    """Max position error (m) and rotation error (rad) of `motion`'s end-effector path over one period.

    desired(tau (count,)) -> (count, 3) the target positions at the same phases. `stop_above`
    (m): stop at the end of the first CHUNK of points whose position error is above it (the
    maxima are then those found so far, the position error above `stop_above`).
    """
    tau = np.arange(count) * (motion.period / count)
    f = motion.evaluate_many(tau)[0]
    target = desired(tau)
    model, data, fid = robot.model, robot.data, robot.model.getFrameId(robot.ee_frame)
    positions, rotations = np.empty((count, 3)), np.empty((count, 3, 3))
    pos, rot = 0.0, 0.0
    for first in range(0, count, CHUNK):
        last = min(first + CHUNK, count)
        for k in range(first, last):
            pin.forwardKinematics(model, data, f[k])
            M = pin.updateFramePlacement(model, data, fid)
            positions[k], rotations[k] = M.translation, M.rotation
        pos = max(pos, float(np.linalg.norm(positions[first:last] - target[first:last], axis=1).max()))
        rot = max(rot, float(rotation_angles(rotation.T @ rotations[first:last]).max()))
        if stop_above is not None and pos > stop_above:
            break
    return pos, rot


def fit_loop(
    robot: Robot,
    qs: np.ndarray,
    period: float,
    desired: Callable[[np.ndarray], np.ndarray],
    *,
    rotation: np.ndarray,
    tolerance: float,
    max_harmonics: int,
    name: str,
) -> FitResult:
    """Fit the closed joint loop qs (N, n) rad (samples at tau_j = j P / N) by the fewest harmonics.

    Args:
        desired: tau (M,) s -> (M, 3) m, the desired end-effector path.
        rotation: (3, 3) the tool orientation held along the path.
        tolerance: largest allowed end-effector error (m).
        max_harmonics: give up above this m.

    Raises:
        ValueError: no m <= max_harmonics meets the tolerance (states the best error reached).
    """
    offset, cos, sin = fourier_coefficients(qs)
    top = min(max_harmonics, cos.shape[1])
    count = OVERSAMPLE * qs.shape[0]
    errors: list[float] = []
    for m in range(1, top + 1):
        motion = FourierMotion(offset, cos[:, :m], sin[:, :m], period=period, name=name)
        pos, rot = ee_errors(robot, motion, desired, rotation, count, stop_above=tolerance)
        errors.append(pos)
        if pos <= tolerance:
            return FitResult(motion, m, pos, rot, errors)
    # none would do: the whole grid of each, for the best one named
    errors = [ee_errors(robot, FourierMotion(offset, cos[:, :m], sin[:, :m], period=period, name=name),
                        desired, rotation, count)[0] for m in range(1, top + 1)]
    best = int(np.argmin(errors))
    raise ValueError(
        f"motion {name!r}: no Fourier fit with at most {top} harmonics reaches the end-effector tolerance "
        f"{tolerance * 1e3:.3g} mm; the best was {errors[best] * 1e3:.3g} mm with {best + 1} harmonics "
        "(smooth the path, slow it down, or raise max_harmonics/samples)"
    )
