"""Errors raised by the CPG core. Each message is one line naming what is wrong and what is allowed."""

from __future__ import annotations


class CPGError(ValueError):
    """Invalid input to the CPG core (gains, limits, motions, scenario files)."""


class InfeasibleMotionError(CPGError):
    """A desired trajectory leaves the position limits (or the velocity limit at a given period).

    Attributes:
        joint: 0-based joint index.
        time: phase (s) at which the worst violation happens, within one period.
        value: the offending value (rad or rad/s).
        bound: the limit it breaks (rad or rad/s).
    """

    def __init__(self, message: str, *, joint: int, time: float, value: float, bound: float):
        super().__init__(message)
        self.joint, self.time, self.value, self.bound = joint, time, value, bound


class PeriodTooShortError(CPGError):
    """The requested period makes the motion faster than the velocity limit.

    Attributes:
        period: the requested period (s).
        t_min: the shortest feasible period (s); any period strictly above it is allowed.
    """

    def __init__(self, message: str, *, period: float, t_min: float, joint: int):
        super().__init__(message)
        self.period, self.t_min, self.joint = period, t_min, joint
