"""Lengths, points and parts of a shape as a therapist reads them: in cm, named in plain words.

The base frame: x forward from the robot, y to its left, z up. A part of a shape is the side of
its centre a point lies on, along the axis where it is farthest from the centre ("the circle's
top", "the line's front").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: (axis, sign) -> the part of a shape on that side of its centre
PARTS: dict[tuple[int, int], str] = {(0, 1): "front", (0, -1): "back", (1, 1): "left",
                                     (1, -1): "right", (2, 1): "top", (2, -1): "bottom"}
#: a shape's name (the spec's `shape`) as the words say it
SHAPE_WORDS = {"circle": "circle", "line": "line", "figure_eight": "figure-eight"}


def cm_text(value_cm: float) -> str:
    """"3", "2.5", "-12": a length in cm to 0.1 cm, no trailing zeros."""
    rounded = round(float(value_cm), 1)
    return f"{rounded + 0.0:g}"          # + 0.0: no "-0"


def position_text(position_m: Sequence[float] | np.ndarray) -> str:
    """"(65, 10, 52) cm": a point of the base frame (m) in cm."""
    return "(" + ", ".join(cm_text(100.0 * float(v)) for v in position_m) + ") cm"


def part_text(point_m: Sequence[float] | np.ndarray, centre_m: Sequence[float] | np.ndarray) -> str:
    """"top", "front", ...: the part of a shape centred at `centre_m` that `point_m` is on
    ("centre" within 1 mm of it); both (3,) m."""
    offset = np.asarray(point_m, dtype=np.float64) - np.asarray(centre_m, dtype=np.float64)
    axis = int(np.argmax(np.abs(offset)))
    if abs(offset[axis]) < 1e-3:
        return "centre"
    return PARTS[(axis, 1 if offset[axis] > 0 else -1)]


def shape_point_text(shape: str, point_m: Sequence[float] | np.ndarray,
                     centre_m: Sequence[float] | np.ndarray) -> str:
    """"the circle's top, at (60, 0, 57) cm": a point of a shape, in words and cm."""
    name = SHAPE_WORDS.get(shape, shape)
    return f"the {name}'s {part_text(point_m, centre_m)}, at {position_text(point_m)}"


__all__ = ["PARTS", "SHAPE_WORDS", "cm_text", "part_text", "position_text", "shape_point_text"]
