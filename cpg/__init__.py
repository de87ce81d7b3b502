"""cpg: the integrated programmable Central Pattern Generator with bounded output.

Pure numerics (numpy, numba, pydantic): no server, web, viser or Pinocchio code. The equations
(Pasandi, Sadeghian, Keshmiri, Pucci; two printed errors corrected) are written out in
docs/math.md. `cpg.timeline.play` is the one loop that steps an oscillator through a timeline.

    >>> import numpy as np, cpg
    >>> limits = cpg.JointLimits(lower=[-1.2], upper=[1.2], max_velocity=[2.0])
    >>> loop = cpg.FourierMotion(offset=[0.1], cos=[[0.3]], sin=[[0.2]], period=4.0, name="loop")
    >>> osc = cpg.BoundedOscillator(limits, cpg.Gains(B=15, K=10, D=25, gamma=10), loop,
    ...                             position=[1.0], velocity=[0.0])
    >>> status = osc.advance(5000)          # 5 s at dt = 1 ms
    >>> bool(abs(osc.y[0]) < 1.2 and osc.lyapunov < 1e-6)
    True
"""

from typing import TYPE_CHECKING

from cpg.errors import CPGError, InfeasibleMotionError, PeriodTooShortError
from cpg.motion import ConstantMotion, FourierMotion, Motion, motion_from_dict
from cpg.params import DEFAULT_SATURATION_P, Gains, JointLimits
from cpg.status import StepStatus

if TYPE_CHECKING:
    from cpg.oscillator import BoundedOscillator, UnboundedOscillator, prepare
    from cpg.scenario import Scenario, SimulationResult, load_scenario, simulate

__all__ = [
    "BoundedOscillator", "CPGError", "ConstantMotion", "DEFAULT_SATURATION_P", "FourierMotion", "Gains",
    "InfeasibleMotionError", "JointLimits", "Motion", "PeriodTooShortError", "StepStatus",
    "UnboundedOscillator", "load_scenario", "motion_from_dict", "prepare", "simulate",
]


def __getattr__(name: str) -> object:
    # loaded only when asked for: the oscillators pull in numba (the compiled kernel), the
    # scenario layer pydantic; a light submodule (cpg.schema for the robot-side client) needs neither
    if name in ("BoundedOscillator", "UnboundedOscillator", "prepare"):
        from cpg import oscillator

        return getattr(oscillator, name)
    if name in ("load_scenario", "simulate", "Scenario", "SimulationResult"):
        from cpg import scenario

        return getattr(scenario, name)
    raise AttributeError(f"module 'cpg' has no attribute {name!r}")
