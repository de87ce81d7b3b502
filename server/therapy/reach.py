"""A patient's reach, in the therapist's terms: where the hand may go and how fast.

The region is an axis-aligned box around a start point (the robot's base frame: x forward from
the robot, y to its left, z up), given by how far the hand may go from the start point forward,
back, left, right, up and down, in cm; and a top hand speed, in cm/s. A box, not a sphere,
because that is how a therapist describes a reach ("20 cm forward but only 5 cm back, 12 cm up"):
the six extents are independent, and a refusal can name the side that is crossed ("the circle's
top 3 cm is outside this patient's reach").

`Reach` is the REST body's field and what the patient's record keeps; the joint bounds it
derives are `server.therapy.reach_limits.derive_limits`, the exercise checks
`server.therapy.reach_checks`. The words here say a point or a side in cm.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from motions.words import cm_text, position_text
from server.records import JSONValue

log = logging.getLogger(__name__)

#: Farthest the region may reach from its start point along each of the six directions (cm).
MAX_EXTENT_CM = 50.0
#: Farthest a start point may be from the robot's base along each axis (cm).
MAX_START_CM = 200.0
#: Slowest and fastest top hand speed (cm/s).
MIN_TOP_SPEED_CM_S, MAX_TOP_SPEED_CM_S = 0.5, 100.0

Side = Literal["forward", "back", "left", "right", "up", "down"]
#: the six sides: (axis, sign) in the base frame
SIDES: dict[Side, tuple[int, float]] = {"forward": (0, 1.0), "back": (0, -1.0), "left": (1, 1.0),
                                        "right": (1, -1.0), "up": (2, 1.0), "down": (2, -1.0)}

Extent = Annotated[float, Field(ge=0, le=MAX_EXTENT_CM, strict=True, allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-MAX_START_CM, le=MAX_START_CM, strict=True,
                                    allow_inf_nan=False)]


class Reach(BaseModel):
    """Where the patient's hand may go: a box around `start_cm` reaching `forward_cm`, ...,
    `down_cm` from it (each 0 to 50 cm), and the top hand speed (cm/s)."""

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra={"examples": [{
        "start_cm": [50, 0, 40], "forward_cm": 15, "back_cm": 5, "left_cm": 10, "right_cm": 10,
        "up_cm": 12, "down_cm": 5, "top_speed_cm_s": 20}]})

    start_cm: tuple[Coordinate, Coordinate, Coordinate] = Field(
        description="the start point [x forward, y left, z up] in cm from the robot's base (the "
                    "console sets it where the hand is)")
    forward_cm: Extent = Field(description="how far the hand may go forward of the start point, cm")
    back_cm: Extent = Field(description="... back (toward the robot), cm")
    left_cm: Extent = Field(description="... to the left (the robot's left, +y), cm")
    right_cm: Extent = Field(description="... to the right, cm")
    up_cm: Extent = Field(description="... up, cm")
    down_cm: Extent = Field(description="... down, cm")
    top_speed_cm_s: float = Field(ge=MIN_TOP_SPEED_CM_S, le=MAX_TOP_SPEED_CM_S, strict=True,
                                  allow_inf_nan=False, description="the top hand speed, cm/s")

    def extent_cm(self, side: Side) -> float:
        """How far the region reaches from the start point toward `side` (cm)."""
        return float(getattr(self, f"{side}_cm"))

    def low_m(self) -> np.ndarray:
        """(3,) m: the box's corner nearest the robot, right and low."""
        return (np.asarray(self.start_cm, dtype=np.float64)
                - [self.back_cm, self.right_cm, self.down_cm]) / 100.0

    def high_m(self) -> np.ndarray:
        """(3,) m: the box's corner farthest forward, left and up."""
        return (np.asarray(self.start_cm, dtype=np.float64)
                + [self.forward_cm, self.left_cm, self.up_cm]) / 100.0

    def start_m(self) -> np.ndarray:
        """(3,) m: the start point."""
        return np.asarray(self.start_cm, dtype=np.float64) / 100.0


def stored_reach(value: JSONValue) -> Reach | None:
    """The `Reach` a patient's record keeps (None when none, or when the stored value no
    longer reads as one: the patient keeps their joint ranges)."""
    if value is None:
        return None
    try:
        return Reach.model_validate(value)
    except ValidationError as exc:
        log.warning("therapy: a stored reach does not read (%s); it is left out", exc.errors()[:1])
        return None


# ---------------------------------------------------------------------- words
#: side -> how an offset that way is said from the start point
_OFFSET_WORDS: dict[Side, str] = {"forward": "{} cm forward", "back": "{} cm back",
                                  "left": "{} cm to the left", "right": "{} cm to the right",
                                  "up": "{} cm up", "down": "{} cm down"}
#: side -> where the region's limit that way is, from the start point (and whether "of" follows)
_LIMIT_WORDS: dict[Side, tuple[str, bool]] = {
    "forward": ("{} cm in front", True), "back": ("{} cm behind", False),
    "left": ("{} cm to the left", True), "right": ("{} cm to the right", True),
    "up": ("{} cm above", False), "down": ("{} cm below", False)}


def join_words(parts: Sequence[str]) -> str:
    """"a", "a and b", "a, b and c"."""
    if len(parts) <= 1:
        return "".join(parts)
    return ", ".join(parts[:-1]) + " and " + parts[-1]


def offset_text(point_m: Sequence[float] | np.ndarray, start_m: Sequence[float] | np.ndarray) -> str:
    """Where a point is from the start point, in cm: "15 cm forward, 10 cm to the left and 12 cm
    up from the start point" ("the start point" itself when under 0.05 cm away)."""
    offset = 100.0 * (np.asarray(point_m, dtype=np.float64) - np.asarray(start_m, dtype=np.float64))
    parts = []
    for side, (axis, sign) in SIDES.items():
        if sign * offset[axis] >= 0.05:
            parts.append(_OFFSET_WORDS[side].format(cm_text(abs(offset[axis]))))
    return f"{join_words(parts)} from the start point" if parts else "the start point"


def limit_text(reach: Reach, sides: Sequence[Side]) -> str:
    """"up to 12 cm above, 5 cm below and 10 cm to the left of the start point": where the
    region ends toward each of `sides` (at least one)."""
    parts = [_LIMIT_WORDS[s][0].format(cm_text(reach.extent_cm(s))) for s in sides]
    of = " of" if _LIMIT_WORDS[sides[-1]][1] else ""
    return f"up to {join_words(parts)}{of} the start point"


def reach_text(reach: Reach) -> str:
    """The reach in one line: "15 cm forward, 5 cm back, ... of the start point (50, 0, 40) cm;
    top hand speed 20 cm/s"."""
    sides = ", ".join(f"{cm_text(reach.extent_cm(s))} cm {s}" for s in SIDES)
    return (f"{sides} of the start point {position_text(reach.start_m())}; top hand speed "
            f"{cm_text(reach.top_speed_cm_s)} cm/s")


__all__ = ["MAX_EXTENT_CM", "MAX_START_CM", "MAX_TOP_SPEED_CM_S", "MIN_TOP_SPEED_CM_S", "SIDES",
           "Reach", "Side", "join_words", "limit_text", "offset_text", "reach_text", "stored_reach"]
