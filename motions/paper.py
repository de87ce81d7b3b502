"""The paper's rehabilitation timeline, in one place: which of the iiwa library's motions plays
from when, and at what period. The experiment (`experiments.rehab`) plays it offline and checks
it; the console's "paper's program" button plays it on the station with the library's names."""

from __future__ import annotations

from typing import NamedTuple


class PaperStep(NamedTuple):
    """From `t` (s) play `motion` at `period` (s; None: a posture)."""

    t: float
    motion: str
    period: float | None


#: the rehabilitation experiment: horizontal circle at T = 10 s, then 7 s, the vertical circle at
#: 7 s, the horizontal circle at 15 s, then the centre posture
REHAB_STEPS: tuple[PaperStep, ...] = (
    PaperStep(0.0, "horizontal_circle", 10.0),
    PaperStep(26.0, "horizontal_circle", 7.0),
    PaperStep(48.0, "vertical_circle", 7.0),
    PaperStep(72.0, "horizontal_circle", 15.0),
    PaperStep(100.0, "centre", None),
)
