"""What a gait is asked to be: `GaitSpec` (step length and time, double-support share, swing
clearance, hip height, ZMP roll, hip lag) and the paper's five gaits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

@dataclass(frozen=True)
class GaitSpec:
    """What to design. Lengths in m, times in s.

    Attributes:
        step_length: L, distance between consecutive footholds.
        step_time: T, one step; the stride (the motion's period) is 2 T.
        ds_fraction: double-support share of each step.
        clearance: peak height of the swinging sole; default 0.02 + 0.1 L, at most 0.05.
        hip_height: constant hip height; default the highest (<= HIP_HEIGHT_MAX) that keeps
            every leg within EXTENSION_MAX of full stretch.
        zmp_roll: how far the ZMP moves forward inside the supporting foot during single
            support; default min(0.09, L / 2).
        hip_lag: how far the hip runs behind the planned COM (the torso leans forward to make
            it up); default: what balances the front and rear leg stretch (see `design._lean_shift`).
    """

    step_length: float
    step_time: float
    ds_fraction: float = 0.1
    clearance: float | None = None
    hip_height: float | None = None
    zmp_roll: float | None = None
    hip_lag: float | None = None

    def __post_init__(self):
        for key, lo, hi in (("step_length", 0.0, 1.2), ("step_time", 0.2, 20.0), ("ds_fraction", 0.05, 0.6)):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo < v <= hi):
                raise ValueError(f"gait {key} is {v!r}; allowed: a number in ({lo}, {hi}]")

    @property
    def name(self) -> str:
        return f"walk_L{round(self.step_length * 100):d}_T{self.step_time:g}"

    @property
    def stride_period(self) -> float:
        return 2.0 * self.step_time

    @property
    def swing_clearance(self) -> float:
        return self.clearance if self.clearance is not None else min(0.05, 0.02 + 0.1 * self.step_length)

    @property
    def roll(self) -> float:
        return self.zmp_roll if self.zmp_roll is not None else min(0.09, 0.5 * self.step_length)


#: the paper's five gaits (step length m, step time s), in timeline order
#: (the two fast gaits swing lower, and the 80 cm step rolls the ZMP further inside the foot,
#: to keep speed margin and theta3 inside its bound; see README)
PAPER_GAITS: tuple[GaitSpec, ...] = (
    GaitSpec(0.50, 2.0), GaitSpec(0.50, 1.0, clearance=0.03), GaitSpec(0.80, 1.7, clearance=0.03, zmp_roll=0.15),
    GaitSpec(0.20, 4.0), GaitSpec(0.10, 4.0),
)
STANDING_NAME = "standing"
