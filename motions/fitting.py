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
        errors: position error (m) for every m tried, index m-1.
    """

    motion: FourierMotion
    harmonics: int
    position_error: float
    orientation_error: float
    errors: list[float]


def ee_errors(robot: Robot, motion: FourierMotion, desired: Callable[[np.ndarray], np.ndarray], rotation: np.ndarray, count: int) -> tuple[float, float]:
    """Max position error (m) and rotation error (rad) of `motion`'s end-effector path over one period.

    desired(tau (count,)) -> (count, 3) the target positions at the same phases.
    """
    tau = np.arange(count) * (motion.period / count)
    f = motion.evaluate_many(tau)[0]
    target = desired(tau)
    model, data, fid = robot.model, robot.data, robot.model.getFrameId(robot.ee_frame)
    pos, rot = 0.0, 0.0
    for k in range(count):
        pin.forwardKinematics(model, data, f[k])
        M = pin.updateFramePlacement(model, data, fid)
        pos = max(pos, float(np.linalg.norm(M.translation - target[k])))
        rot = max(rot, float(np.linalg.norm(pin.log3(rotation.T @ M.rotation))))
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
        pos, rot = ee_errors(robot, motion, desired, rotation, count)
        errors.append(pos)
        if pos <= tolerance:
            return FitResult(motion, m, pos, rot, errors)
    best = int(np.argmin(errors))
    raise ValueError(
        f"motion {name!r}: no Fourier fit with at most {top} harmonics reaches the end-effector tolerance "
        f"{tolerance * 1e3:.3g} mm; the best was {errors[best] * 1e3:.3g} mm with {best + 1} harmonics "
        "(smooth the path, slow it down, or raise max_harmonics/samples)"
    )
