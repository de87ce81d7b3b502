"""Joint limits and CPG gains: validated once, at construction."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cpg.errors import CPGError

#: Saturation exponent used when the exact psi is not safe (docs/math.md, "psi"): the larger p, the
#: smaller the residual of V3; p = 8 leaves about 1e-5 on the paper's 3-joint test.
DEFAULT_SATURATION_P = 8.0


def as_vector(value, n: int | None, key: str) -> np.ndarray:
    """Return `value` as a finite float64 vector of length n (a scalar is broadcast).

    Raises CPGError naming `key`, the joint and the value when it is not finite or the length is wrong.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CPGError(f"{key}: expected a list of numbers, got {value!r}") from None
    if arr.ndim == 0:
        if n is None:
            raise CPGError(f"{key}: expected a list of numbers, got the scalar {float(arr)!r}")
        arr = np.full(n, float(arr))
    if arr.ndim != 1:
        raise CPGError(f"{key}: expected a list of numbers, got an array of shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise CPGError(f"{key}: expected {n} values (one per joint), got {arr.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        j = int(bad[0])
        raise CPGError(f"{key}[{j}] (joint {j + 1}) is {arr[j]!r}; it must be a finite number")
    return arr


@dataclass(frozen=True)
class JointLimits:
    """Strict per-joint bounds: lower < y < upper (rad) and |dy| < max_velocity (rad/s).

    Attributes:
        lower, upper, max_velocity: shape (n,).
    """

    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray

    def __init__(self, lower, upper, max_velocity):
        lower_arr = as_vector(lower, None, "limits.lower")
        n = lower_arr.shape[0]
        upper_arr = as_vector(upper, n, "limits.upper")
        vmax = as_vector(max_velocity, n, "limits.max_velocity")
        for j in range(n):
            if not lower_arr[j] < upper_arr[j]:
                raise CPGError(
                    f"limits: joint {j + 1} has lower {lower_arr[j]:g} >= upper {upper_arr[j]:g} rad; "
                    "lower must be strictly below upper"
                )
            if not vmax[j] > 0:
                raise CPGError(f"limits.max_velocity[{j}] (joint {j + 1}) is {vmax[j]:g}; it must be > 0 rad/s")
        for name, arr in (("lower", lower_arr), ("upper", upper_arr), ("max_velocity", vmax)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.lower.shape[0])

    @property
    def center(self) -> np.ndarray:
        """y_avg = (upper + lower) / 2, shape (n,), rad."""
        return (self.upper + self.lower) / 2.0

    @property
    def half_range(self) -> np.ndarray:
        """d_y = (upper - lower) / 2, shape (n,), rad."""
        return (self.upper - self.lower) / 2.0

    def check_state(self, position: np.ndarray, velocity: np.ndarray, key: str = "initial") -> None:
        """Raise CPGError unless position and velocity are strictly inside the limits."""
        for j in range(self.n):
            if not self.lower[j] < position[j] < self.upper[j]:
                raise CPGError(
                    f"{key}.position[{j}] (joint {j + 1}) is {position[j]:g} rad; it must be strictly inside "
                    f"({self.lower[j]:g}, {self.upper[j]:g})"
                )
            if not abs(velocity[j]) < self.max_velocity[j]:
                raise CPGError(
                    f"{key}.velocity[{j}] (joint {j + 1}) is {velocity[j]:g} rad/s; |velocity| must be below "
                    f"{self.max_velocity[j]:g}"
                )

    def to_dict(self) -> dict[str, list[float]]:
        """{"lower", "upper" (rad), "max_velocity" (rad/s)}: n numbers each, as JSON keeps them."""
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(), "max_velocity": self.max_velocity.tolist()}


@dataclass(frozen=True)
class Gains:
    """CPG gains. B, K, D are diagonal (scalar broadcast to every joint or one value per joint).

    Attributes:
        B, K, D: positive; the bounded oscillator also needs K_i D_i > B_i^2 (docs/math.md).
        gamma: phase coupling >= 0. 0 gives trajectory tracking (AS), >> 1 limit-cycle tracking (AOS).
        p: psi form. "auto": exact psi where Theorem 2 holds for the current motion, else the smooth
            saturation with p = DEFAULT_SATURATION_P; None: exact psi always; a number > 0: saturation
            with that p always.
    """

    B: float | tuple[float, ...] = 15.0
    K: float | tuple[float, ...] = 10.0
    D: float | tuple[float, ...] | None = 25.0
    gamma: float = 10.0
    p: "str | float | None" = field(default="auto")

    def __post_init__(self):
        for key in ("B", "K", "D"):
            value = getattr(self, key)
            if value is None:
                continue
            arr = np.atleast_1d(np.array(value, dtype=np.float64))
            for j, v in enumerate(arr):
                if not np.isfinite(v) or v <= 0:
                    where = f"gains.{key}" if arr.size == 1 else f"gains.{key}[{j}] (joint {j + 1})"
                    raise CPGError(f"{where} is {float(v):g}; gains must be finite and > 0")
            object.__setattr__(self, key, float(arr[0]) if arr.size == 1 else tuple(float(v) for v in arr))
        if not (np.isfinite(self.gamma) and self.gamma >= 0):
            raise CPGError(f"gains.gamma is {self.gamma!r}; it must be a finite number >= 0")
        object.__setattr__(self, "gamma", float(self.gamma))
        if self.p is not None and self.p != "auto":
            if isinstance(self.p, str) or not (np.isfinite(self.p) and self.p > 0):
                raise CPGError(f"gains.p is {self.p!r}; use null (exact psi), a number > 0, or 'auto'")
            object.__setattr__(self, "p", float(self.p))

    def broadcast(self, n: int, *, bounded: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (B, K, D) as float64 arrays of shape (n,); checks K_i D_i > B_i^2 when bounded."""
        B = as_vector(self.B, n, "gains.B")
        K = as_vector(self.K, n, "gains.K")
        if self.D is None:
            if bounded:
                raise CPGError("gains.D is missing; the bounded oscillator needs D > 0 with K_i D_i > B_i^2")
            D = np.zeros(n)
        else:
            D = as_vector(self.D, n, "gains.D")
        if bounded:
            for j in range(n):
                if not K[j] * D[j] > B[j] ** 2:
                    raise CPGError(
                        f"gains: joint {j + 1} has K*D = {K[j] * D[j]:g} <= B^2 = {B[j] ** 2:g}; "
                        "the bounded oscillator needs K_i D_i > B_i^2"
                    )
        return B, K, D

    def replace(self, **changes) -> "Gains":
        values = {"B": self.B, "K": self.K, "D": self.D, "gamma": self.gamma, "p": self.p}
        values.update(changes)
        return Gains(**values)

    def to_dict(self) -> dict:
        def plain(v):
            return list(v) if isinstance(v, tuple) else v

        return {"B": plain(self.B), "K": plain(self.K), "D": plain(self.D), "gamma": self.gamma, "p": self.p}
