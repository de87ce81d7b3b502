"""Desired joint trajectories: periodic Fourier series and constant postures.

A periodic motion with nominal period P (s) is

    f_i(tau) = offset_i + sum_{k=1..m} cos[i,k-1] cos(2 pi k tau / P) + sin[i,k-1] sin(2 pi k tau / P)

and is played at any period T as f(phi) = f_n(P phi / T) (docs/math.md, correction B). That is the same
series with fundamental angular rate omega = 2 pi / T, so every derivative with respect to phi is
analytic: the k-th harmonic's derivatives carry (k omega), (k omega)^2, (k omega)^3.
A constant posture is the same object with no harmonics (m = 0): f' = f'' = f''' = 0.
"""

from __future__ import annotations

import math
from typing import Union

import numpy as np

from cpg.errors import CPGError, InfeasibleMotionError, PeriodTooShortError
from cpg.params import JointLimits, as_vector

#: Samples per period used to locate extrema before Newton refinement.
_GRID = 2048


def fourier_series(offset: np.ndarray, cos: np.ndarray, sin: np.ndarray, omega: float, phis) -> tuple:
    """f and its first three derivatives for offset (n,) and cos, sin (n, m) harmonics of fundamental
    rate omega (rad/s), at phases phis (N,) s: four arrays of shape (N, n). The one numpy evaluation
    of a Fourier motion (the compiled kernel has its own loop)."""
    phis = np.asarray(phis, dtype=np.float64)
    k = np.arange(1, cos.shape[1] + 1, dtype=np.float64)
    w = omega * k                                   # (m,) rad/s per harmonic
    theta = np.outer(phis, w)                       # (N, m)
    c, s = np.cos(theta), np.sin(theta)
    f = offset + c @ cos.T + s @ sin.T
    f1 = (c * w) @ sin.T - (s * w) @ cos.T
    f2 = -(c * w**2) @ cos.T - (s * w**2) @ sin.T
    f3 = (s * w**3) @ cos.T - (c * w**3) @ sin.T
    return f, f1, f2, f3


class FourierMotion:
    """A periodic joint trajectory given by a Fourier series.

    Args:
        offset: shape (n,), rad.
        cos, sin: shape (n, m), rad; column k-1 holds harmonic k.
        period: nominal period P (s) at which the coefficients were fitted.
        name: a label (used in messages and outputs).
    """

    def __init__(self, offset, cos, sin, period: float, name: str = "motion"):
        self.name = str(name)
        self.offset = as_vector(offset, None, f"motions.{name}.offset")
        n = self.offset.shape[0]
        self.cos = self._matrix(cos, n, f"motions.{name}.cos")
        self.sin = self._matrix(sin, n, f"motions.{name}.sin")
        if self.cos.shape != self.sin.shape:
            raise CPGError(
                f"motions.{name}: cos has shape {self.cos.shape} but sin has {self.sin.shape}; "
                "both must be (joints, harmonics)"
            )
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise CPGError(f"motions.{name}.period is {period!r}; it must be a finite number > 0 s")
        self.period = float(period)
        for arr in (self.offset, self.cos, self.sin):
            arr.setflags(write=False)
        # the path's extremes and the speed at the nominal period do not depend on the period
        # played (the speed scales with P / T) nor, for the extremes, on the limits: computed
        # once per motion (and the Theorem 2 margin once per limits), so check() and
        # theorem2_holds() at any new period cost a few vector operations, not a grid search
        self._path_extremes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._nominal_speed: np.ndarray | None = None
        self._theorem2_nominal: dict[tuple, float] = {}

    @staticmethod
    def _matrix(value, n: int, key: str) -> np.ndarray:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise CPGError(f"{key}: expected {n} rows of equal length (joints x harmonics) of numbers") from None
        if arr.ndim == 1 and arr.size == 0:
            arr = arr.reshape(n, 0)
        if arr.ndim != 2 or arr.shape[0] != n:
            raise CPGError(f"{key}: expected {n} rows (one per joint) of harmonics, got shape {arr.shape}")
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            j, k = bad[0]
            raise CPGError(f"{key}[{j}][{k}] (joint {j + 1}, harmonic {k + 1}) is {arr[j, k]!r}; it must be finite")
        return arr

    # -- basic facts ---------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.offset.shape[0])

    @property
    def harmonics(self) -> int:
        """Number of harmonics m."""
        return int(self.cos.shape[1])

    @property
    def is_periodic(self) -> bool:
        return True

    def play_period(self, period: float | None) -> float:
        """The period the motion is played at: `period`, or the nominal one when None."""
        if period is None:
            return self.period
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise CPGError(f"period is {period!r}; it must be a finite number > 0 s")
        return float(period)

    def coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(offset (n,), cos (n, m), sin (n, m)) for the compiled kernels."""
        return self.offset, self.cos, self.sin

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self, phi: float, period: float | None = None):
        """f, f', f'', f''' at phase phi (s) when played at `period`; each shape (n,), rad and rad/s^k."""
        f, f1, f2, f3 = self.evaluate_many(np.array([phi], dtype=np.float64), period)
        return f[0], f1[0], f2[0], f3[0]

    def evaluate_many(self, phis: np.ndarray, period: float | None = None):
        """Vectorised `evaluate`: phis shape (N,) -> four arrays of shape (N, n)."""
        return fourier_series(self.offset, self.cos, self.sin, 2.0 * math.pi / self.play_period(period), phis)

    def sample(self, period: float | None = None, count: int = 200):
        """(phis (count,), f (count, n), f' (count, n)) over one period, phis in [0, T)."""
        T = self.play_period(period)
        phis = np.arange(count) * (T / count)
        f, f1, _, _ = self.evaluate_many(phis, T)
        return phis, f, f1

    def _extreme(self, order: int, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per joint: (phase of max, max, phase of min, min) of the order-th derivative over a period.

        A dense grid finds each extremum, then Newton steps on the next derivative refine it.
        """
        phis = np.arange(_GRID) * (period / _GRID)
        derivs = self.evaluate_many(phis, period)
        values = derivs[order]
        out = []
        for pick in (np.argmax, np.argmin):
            idx = pick(values, axis=0)
            phase = phis[idx].copy()
            for j in range(self.n):
                p = phase[j]
                for _ in range(6):
                    d = self.evaluate_many(np.array([p]), period)
                    slope, curv = d[order + 1][0, j], d[order + 2][0, j] if order + 2 < 4 else None
                    if curv is None or curv == 0.0:
                        break
                    p_new = p - slope / curv
                    if abs(p_new - p) > period / _GRID:  # stay in the grid cell's basin
                        break
                    p = p_new
                phase[j] = p % period
            val = self.evaluate_many(phase, period)[order][np.arange(self.n), np.arange(self.n)]
            if pick is np.argmax:
                val = np.maximum(val, values.max(axis=0))
            else:
                val = np.minimum(val, values.min(axis=0))
            out += [phase, val]
        return out[0], out[1], out[2], out[3]

    # -- feasibility ---------------------------------------------------------------------------
    def max_speed(self, period: float | None = None) -> np.ndarray:
        """max over phi of |f_i'(phi)| at `period`, shape (n,), rad/s."""
        T = self.play_period(period)
        if T == self.period:
            return self._speed_at_nominal().copy()
        _, vmax, _, vmin = self._extreme(1, T)
        return np.maximum(np.abs(vmax), np.abs(vmin))

    def _speed_at_nominal(self) -> np.ndarray:
        """max |f'| per joint at the nominal period (n,), rad/s; computed once."""
        if self._nominal_speed is None:
            _, vmax, _, vmin = self._extreme(1, self.period)
            self._nominal_speed = np.maximum(np.abs(vmax), np.abs(vmin))
        return self._nominal_speed

    def _extremes_of_path(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(phase of max, max, phase of min, min) of f per joint at the nominal period; once."""
        if self._path_extremes is None:
            self._path_extremes = self._extreme(0, self.period)
        return self._path_extremes

    def t_min(self, limits: JointLimits) -> float:
        """Shortest feasible period (s): T_min = P * max_i max_phi |f_n,i'| / v_max,i.

        Any period strictly above T_min keeps |f'| < v_max (docs/math.md, correction B).
        """
        self._check_size(limits)
        ratio = self._speed_at_nominal() / limits.max_velocity
        return float(self.period * ratio.max())

    def check(self, limits: JointLimits, period: float | None = None) -> None:
        """Raise unless f stays strictly inside the position limits and f' under the speed limit.

        Raises:
            InfeasibleMotionError: names the joint, the phase (s) and the value that breaks a bound.
            PeriodTooShortError: the period is at or below T_min (stated in the message).
        """
        self._check_size(limits)
        T = self.play_period(period)
        # the path does not depend on the period: its extremes at the nominal one (no
        # overflow for absurd periods), the time stated at the requested one
        tmax, fmax, tmin, fmin = self._extremes_of_path()
        tmax, tmin = tmax * (T / self.period), tmin * (T / self.period)
        for j in range(self.n):
            if not fmax[j] < limits.upper[j]:
                raise InfeasibleMotionError(
                    f"motion '{self.name}': joint {j + 1} reaches {fmax[j]:.6g} rad at t = {tmax[j]:.4g} s, "
                    f"not below its upper limit {limits.upper[j]:.6g} rad",
                    joint=j, time=float(tmax[j]), value=float(fmax[j]), bound=float(limits.upper[j]),
                )
            if not fmin[j] > limits.lower[j]:
                raise InfeasibleMotionError(
                    f"motion '{self.name}': joint {j + 1} reaches {fmin[j]:.6g} rad at t = {tmin[j]:.4g} s, "
                    f"not above its lower limit {limits.lower[j]:.6g} rad",
                    joint=j, time=float(tmin[j]), value=float(fmin[j]), bound=float(limits.lower[j]),
                )
        # compare periods, not speed ratios: at T = T_min the ratio rounds to 1 - 1e-16
        nominal_ratio = self._speed_at_nominal() / limits.max_velocity
        j = int(np.argmax(nominal_ratio))
        t_min = float(self.period * nominal_ratio[j])
        if not T > t_min:
            with np.errstate(over="ignore"):
                speed = nominal_ratio[j] * limits.max_velocity[j] * (self.period / T)
            raise PeriodTooShortError(
                f"motion '{self.name}': period {T:g} s is too short: joint {j + 1} would move at "
                f"{speed:.4g} rad/s, limit {limits.max_velocity[j]:.4g} rad/s; "
                f"the shortest allowed period is {t_min:.4g} s (T must be > T_min)",
                period=T, t_min=t_min, joint=j,
            )

    def is_feasible(self, limits: JointLimits, period: float | None = None) -> bool:
        """True when `check` passes: strictly inside the position limits and faster than T_min."""
        try:
            self.check(limits, period)
        except CPGError:
            return False
        return True

    def theorem2_margin(self, limits: JointLimits, period: float | None = None) -> float:
        """max over phi, joints of d_y^2 |f'| / ((d_y^2 - (f - y_avg)^2) v_max); < 1 means Theorem 2 holds.

        Under Theorem 2's condition |u| < 1 for every finite state, so the exact psi is safe.
        """
        self._check_size(limits)
        T = self.play_period(period)
        P = self.period
        key = _limits_key(limits)
        margin = self._theorem2_nominal.get(key)
        if margin is None:
            phis = np.arange(_GRID) * (P / _GRID)
            f, f1, _, _ = self.evaluate_many(phis, P)  # at the nominal period; |f'| scales with P / T
            a = (f - limits.center) / limits.half_range
            b = f1 / limits.max_velocity
            with np.errstate(divide="ignore"):
                margin = self._theorem2_nominal[key] = float(np.max(np.abs(b) / (1.0 - a**2)))
        return margin * (P / T)

    def theorem2_holds(self, limits: JointLimits, period: float | None = None) -> bool:
        """True when Theorem 2's condition holds with a 1 % margin (sampling safety) at `period`."""
        return self.theorem2_margin(limits, period) < 0.99

    def _check_size(self, limits: JointLimits) -> None:
        if limits.n != self.n:
            raise CPGError(f"motion '{self.name}' has {self.n} joints but the limits have {limits.n}")

    # -- (de)serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "type": "fourier", "period": self.period, "offset": self.offset.tolist(),
            "cos": self.cos.tolist(), "sin": self.sin.tolist(),
        }

    def __repr__(self) -> str:
        return f"FourierMotion(name={self.name!r}, n={self.n}, harmonics={self.harmonics}, period={self.period:g})"


class ConstantMotion(FourierMotion):
    """A constant posture f = position (shape (n,), rad): f' = f'' = f''' = 0, so psi = 0 and W = 0.

    It has no period; `period` arguments are accepted and ignored so postures and periodic motions
    share one interface.
    """

    def __init__(self, position, name: str = "posture"):
        position = as_vector(position, None, f"motions.{name}.position")
        n = position.shape[0]
        super().__init__(position, np.zeros((n, 0)), np.zeros((n, 0)), period=1.0, name=name)

    @property
    def position(self) -> np.ndarray:
        return self.offset

    @property
    def is_periodic(self) -> bool:
        return False

    def play_period(self, period: float | None) -> float:
        return 1.0  # any positive number: the series has no harmonics

    def t_min(self, limits: JointLimits) -> float:
        self._check_size(limits)
        return 0.0

    def max_speed(self, period: float | None = None) -> np.ndarray:
        return np.zeros(self.n)

    def to_dict(self) -> dict:
        return {"type": "constant", "position": self.offset.tolist()}

    def __repr__(self) -> str:
        return f"ConstantMotion(name={self.name!r}, position={np.round(self.offset, 4).tolist()})"


Motion = Union[FourierMotion, ConstantMotion]


def _limits_key(limits: JointLimits) -> tuple[bytes, bytes, bytes]:
    return (limits.lower.tobytes(), limits.upper.tobytes(), limits.max_velocity.tobytes())


def motion_from_dict(name: str, spec: dict) -> Motion:
    """Build a motion from its JSON form ({"type": "fourier", ...} or {"type": "constant", ...})."""
    kind = spec.get("type", "fourier")
    if kind == "fourier":
        missing = [k for k in ("period", "offset", "cos", "sin") if k not in spec]
        if missing:
            raise CPGError(f"motions.{name}: missing key(s) {', '.join(missing)} for a fourier motion")
        return FourierMotion(spec["offset"], spec["cos"], spec["sin"], spec["period"], name=name)
    if kind == "constant":
        if "position" not in spec:
            raise CPGError(f"motions.{name}: missing key 'position' for a constant motion")
        return ConstantMotion(spec["position"], name=name)
    raise CPGError(f"motions.{name}.type is {kind!r}; allowed: 'fourier', 'constant'")
