"""The therapy panel's forms read as a therapist types them: degrees, centimetres, seconds.

Pure functions, no GUI. What they return is what the therapy service takes
(`server.therapy.service.TherapyService`): a patient's reach as `server.therapy.reach.Reach`
(cm, cm/s: the service derives the joint limits from it), the engineer's joint limits in rad and
rad/s as `cpg.JointLimits` (the service checks them against the robot's, `server.limits`), an
exercise form as the body of `motions.exercises.parse_exercise` in m.
A value that cannot be read raises `FormError` naming the field in the form's words; nothing is
rounded or clamped, except the top speed, which a joint whose own top speed is lower keeps
(`limits_from_form`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cpg
from server.therapy.goal import clean_goal
from server.therapy.reach import (MAX_EXTENT_CM, MAX_START_CM, MAX_TOP_SPEED_CM_S,
                                  MIN_TOP_SPEED_CM_S, SIDES, Reach)
from web import words

if TYPE_CHECKING:
    from cpg import JointLimits
    from motions.exercises import Exercise

#: The form's shape names -> the service's.
SHAPE_NAMES = {"circle": "circle", "line": "line", "figure-eight": "figure_eight"}
#: The form's line directions -> unit vectors (world frame: x forward, y left, z up).
DIRECTION_VECTORS = {"forward and back": (1.0, 0.0, 0.0), "side to side": (0.0, 1.0, 0.0),
                     "up and down": (0.0, 0.0, 1.0)}
#: Largest sizes the service builds (cm): a circle's radius, a line's length, an eight's width.
MAX_SIZE_CM = {"circle": 50.0, "line": 100.0, "figure_eight": 100.0}
#: Longest period (s) the service accepts for a designed exercise.
MAX_PERIOD_S = 600.0
#: Longest code and notes (characters).
MAX_CODE_CHARS, MAX_NOTES_CHARS = 64, 2000
#: Angles are shown to 0.1 deg: a range this close beyond the robot's is the robot's (deg).
DISPLAY_SLACK_DEG = 0.05
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
_MINUS = str.maketrans({"\u2212": "-", "\u2013": "-"})


class FormError(ValueError):
    """A form value that cannot be used: `field` is the form's label, `message` says why."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = f"{field}: {message}"


def parse_number(text: str, field: str, unit: str = "") -> float:
    """A finite number typed into `field` ("7.5", "7,5", "-3", "−3"), else FormError."""
    cleaned = str(text).strip().translate(_MINUS).replace(",", ".")
    if unit:
        cleaned = cleaned.removesuffix(unit).strip()
    try:
        value = float(cleaned)
    except ValueError:
        raise FormError(field, f"{str(text).strip() or '(empty)'!r} is not a number") from None
    if not math.isfinite(value):
        raise FormError(field, f"{str(text).strip()!r} is not a finite number")
    return value


def parse_range_deg(text: str, field: str) -> tuple[float, float]:
    """(lowest, highest) angle in degrees from "-20 to 20" (also "-20 .. 20", "-20; 20",
    "-20, 20", "-20 20"); FormError unless two numbers, the first below the second."""
    raw = str(text).strip().translate(_MINUS).replace("\u00b0", " ")
    if re.search(r"\bto\b|\.\.|;", raw):
        parts = [p for p in re.split(r"\s*(?:\bto\b|\.\.|;)\s*", raw) if p.strip()]
    else:
        parts = [p for p in re.split(r"[\s,]+", raw) if p]
    if len(parts) != 2:
        raise FormError(field, f"{str(text).strip() or '(empty)'!r}: write the lowest and the "
                               "highest angle, e.g. -20 to 20")
    low, high = parse_number(parts[0], field), parse_number(parts[1], field)
    if not low < high:
        raise FormError(field, f"the lowest angle ({words.degrees_text(low)}) must be below the "
                               f"highest ({words.degrees_text(high)})")
    return low, high


def format_range_deg(lower_rad: float, upper_rad: float) -> str:
    """"-20 to 20": a joint's range in rad as the form shows it, in degrees."""
    return (f"{words.degrees_text(math.degrees(lower_rad))} to "
            f"{words.degrees_text(math.degrees(upper_rad))}")


def robot_range_text(lower_rad: float, upper_rad: float) -> str:
    """The robot's range of a joint as the form offers it to a new patient, rounded inward to
    0.1 deg ("-170 to 170")."""
    low = math.ceil(math.degrees(lower_rad) * 10 - 1e-6) / 10
    high = math.floor(math.degrees(upper_rad) * 10 + 1e-6) / 10
    return f"{words.degrees_text(low)} to {words.degrees_text(high)}"


def limits_from_form(ranges: Sequence[str], speed_text: str, robot_limits: JointLimits,
                     joint_labels: Sequence[str]) -> JointLimits:
    """A patient's limits from the form: one "low to high" range (deg) per joint and one top
    speed (deg/s) for every joint, capped at each joint's own top speed.

    robot_limits: the robot's `cpg.JointLimits` (rad, rad/s; n joints). joint_labels: n names
    for the messages. Raises FormError naming the joint when a range is unreadable or outside
    the robot's, or the speed is not > 0.
    """
    n = len(robot_limits.lower)
    if len(ranges) != n or len(joint_labels) != n:
        raise ValueError(f"{len(ranges)} ranges and {len(joint_labels)} labels for {n} joints")
    lower, upper = [], []
    for j, text in enumerate(ranges):
        field = f"{joint_labels[j]}{words.RANGE_SUFFIX}"
        low, high = parse_range_deg(text, field)
        robot_low = math.degrees(float(robot_limits.lower[j]))
        robot_high = math.degrees(float(robot_limits.upper[j]))
        # the form shows angles to 0.1 deg: a range typed at the robot's shown limit is its limit
        if low < robot_low - DISPLAY_SLACK_DEG or high > robot_high + DISPLAY_SLACK_DEG:
            raise FormError(field, f"{words.degrees_text(low)} to {words.degrees_text(high)} goes "
                                   f"beyond the robot's own range ({words.degrees_text(robot_low)}"
                                   f" to {words.degrees_text(robot_high)})")
        lower.append(max(math.radians(low), float(robot_limits.lower[j])))
        upper.append(min(math.radians(high), float(robot_limits.upper[j])))
    speed = parse_number(speed_text, words.SPEED_LABEL)
    if not speed > 0:
        raise FormError(words.SPEED_LABEL, f"must be above 0 deg/s, got {words.degrees_text(speed)}")
    velocity = [min(math.radians(speed), float(v)) for v in robot_limits.max_velocity]
    return cpg.JointLimits(lower, upper, velocity)


def limits_text(limits: dict[str, Sequence[float]]) -> tuple[list[str], str]:
    """(one "low to high" per joint in degrees, the top speed in deg/s) of a patient's limits
    {"lower", "upper", "max_velocity"} in rad and rad/s (the speed shown is the fastest joint's)."""
    ranges = [format_range_deg(lo, hi) for lo, hi in zip(limits["lower"], limits["upper"])]
    speed = words.degrees_text(math.degrees(max(float(v) for v in limits["max_velocity"])))
    return ranges, speed


def clean_code(text: str) -> str:
    """The patient code as stored: trimmed; FormError when empty or longer than MAX_CODE_CHARS."""
    code = " ".join(str(text).split())
    if not code:
        raise FormError(words.CODE_LABEL, "give the patient a code, e.g. P-014")
    if len(code) > MAX_CODE_CHARS:
        raise FormError(words.CODE_LABEL, f"at most {MAX_CODE_CHARS} characters")
    return code


def clean_notes(text: str) -> str:
    notes = str(text).strip()
    if len(notes) > MAX_NOTES_CHARS:
        raise FormError(words.NOTES_LABEL, f"at most {MAX_NOTES_CHARS} characters")
    return notes


def goal_from_form(text: str) -> str | None:
    """The session's goal as typed, cleaned as the service keeps it (`clean_goal`: one line, no
    control characters; None when empty); FormError naming the field when it is too long."""
    try:
        return clean_goal(text)
    except ValueError as exc:
        raise FormError(words.GOAL_LABEL, str(exc)) from None


# ------------------------------------------------------------------ the reach
#: A new patient's form: how far each way (cm) and the top hand speed (cm/s) it offers.
DEFAULT_EXTENT_CM, DEFAULT_HAND_SPEED_CM_S = 10.0, 10.0


@dataclass(frozen=True)
class ReachForm:
    """The reach as typed: the start point "x, y, z" (cm; empty: no reach), how far the hand
    may go each way (cm, one text per side of `server.therapy.reach.SIDES`, in its order) and
    the top hand speed (cm/s)."""

    start_cm: str
    extents_cm: tuple[str, ...]
    top_speed_cm_s: str


def reach_from_form(form: ReachForm) -> Reach | None:
    """The patient's `Reach` from the form, None when the start point is empty; FormError
    naming the field for a value that is unreadable or out of range."""
    from pydantic import ValidationError

    if not str(form.start_cm).strip():
        return None
    start = parse_point_cm(form.start_cm, words.START_LABEL)
    if max(abs(v) for v in start) > MAX_START_CM:
        raise FormError(words.START_LABEL, f"each number must be within {MAX_START_CM:g} cm of "
                                           "the foot of the robot")
    extents: dict[str, float] = {}
    for side, text in zip(SIDES, form.extents_cm, strict=True):
        label = words.EXTENT_LABELS[side]
        value = parse_number(text, label, "cm")
        if not 0 <= value <= MAX_EXTENT_CM:
            raise FormError(label, f"must be between 0 and {MAX_EXTENT_CM:g} cm, got {value:g}")
        extents[f"{side}_cm"] = value
    speed = parse_number(form.top_speed_cm_s, words.HAND_SPEED_LABEL, "cm/s")
    if not MIN_TOP_SPEED_CM_S <= speed <= MAX_TOP_SPEED_CM_S:
        raise FormError(words.HAND_SPEED_LABEL, f"must be between {MIN_TOP_SPEED_CM_S:g} and "
                                                f"{MAX_TOP_SPEED_CM_S:g} cm/s, got {speed:g}")
    try:
        return Reach.model_validate({"start_cm": start, "top_speed_cm_s": speed, **extents})
    except ValidationError as exc:  # pragma: no cover - the checks above come first
        raise FormError(words.START_LABEL, str(exc.errors()[0].get("msg", "not accepted"))) from None


def point_text_cm(point_m: Sequence[float]) -> str:
    """"50.2, 0, 40.1": a point (m) as the start point's input shows it, in cm."""
    return ", ".join(f"{round(100.0 * float(v), 1) + 0.0:g}" for v in point_m)


def reach_form(reach: Reach | None) -> ReachForm:
    """What the form shows of a patient's reach (a new one's defaults, with no start point,
    for None)."""
    if reach is None:
        return ReachForm("", tuple(f"{DEFAULT_EXTENT_CM:g}" for _ in SIDES),
                         f"{DEFAULT_HAND_SPEED_CM_S:g}")
    return ReachForm(", ".join(f"{v:g}" for v in reach.start_cm),
                     tuple(f"{reach.extent_cm(side):g}" for side in SIDES),
                     f"{reach.top_speed_cm_s:g}")


# ------------------------------------------------------------------ exercises
@dataclass(frozen=True)
class ExerciseForm:
    """What the design form holds, as typed. shape: one of words.SHAPES; size_cm: radius,
    length or width; centre_cm: "x, y, z"; plane: one of words.PLANES; tilt_deg: used for a
    tilted plane; direction: one of words.DIRECTIONS (a line); period_s; name (may be empty)."""

    shape: str
    size_cm: str
    centre_cm: str
    plane: str
    tilt_deg: str
    direction: str
    period_s: str
    name: str = ""


def parse_point_cm(text: str, field: str) -> tuple[float, float, float]:
    """(x, y, z) in cm from "60, 0, 50" (commas, semicolons or spaces between), else FormError
    naming `field`."""
    raw = str(text).strip().translate(_MINUS).strip("()[]")
    parts = [p for p in re.split(r"[\s,;]+", raw) if p]
    if len(parts) != 3:
        raise FormError(field, f"{str(text).strip() or '(empty)'!r}: write three numbers in cm, "
                               "forward, left, up, e.g. 60, 0, 50")
    x, y, z = (parse_number(p, field) for p in parts)
    return x, y, z


def parse_centre_cm(text: str) -> tuple[float, float, float]:
    """(x, y, z) in m from "60, 0, 50" (cm; commas, semicolons or spaces between)."""
    x, y, z = parse_point_cm(text, words.CENTRE_LABEL)
    return x / 100.0, y / 100.0, z / 100.0


def motion_name(text: str, shape: str, size_cm: float) -> str:
    """The exercise's motion name: `text` in lower case with _ for spaces and other
    characters dropped ("Circle 7 cm!" -> "circle_7_cm"), or made from the shape and size when
    empty ("circle_7cm"); a name starting with a digit gets "ex_" in front."""
    raw = str(text).strip().lower()
    if not raw:
        raw = f"{shape}_{size_cm:g}cm".replace(".", "_")
    name = re.sub(r"[^a-z0-9_]+", "_", raw.replace("-", "_"))
    name = re.sub(r"_+", "_", name).strip("_")
    if not name:
        raise FormError(words.NAME_LABEL, "use letters or digits, e.g. circle 7 cm")
    if not name[0].isalpha():
        name = "ex_" + name
    name = name[:64].rstrip("_")
    if not _NAME.match(name):  # pragma: no cover - the steps above always give one
        raise FormError(words.NAME_LABEL, f"{text!r} cannot be made into a name")
    return name


def exercise_body(form: ExerciseForm) -> dict[str, object]:
    """The body `motions.exercises.parse_exercise` takes (m, s, deg) from a design form.

    Raises FormError naming the form's field for a value that is unreadable or out of range.
    """
    shape = SHAPE_NAMES.get(form.shape)
    if shape is None:
        raise FormError(words.SHAPE_LABEL, f"{form.shape!r}: choose one of {', '.join(SHAPE_NAMES)}")
    size = parse_number(form.size_cm, words.SIZE_LABEL, "cm")
    if not 0 < size <= MAX_SIZE_CM[shape]:
        raise FormError(words.SIZE_LABEL, f"must be above 0 and at most {MAX_SIZE_CM[shape]:g} cm "
                                          f"for a {form.shape}, got {size:g}")
    period = parse_number(form.period_s, words.DESIGN_PERIOD_LABEL, "s")
    if not 0 < period <= MAX_PERIOD_S:
        raise FormError(words.DESIGN_PERIOD_LABEL,
                        f"must be above 0 and at most {MAX_PERIOD_S:g} s, got {period:g}")
    body: dict[str, object] = {"name": motion_name(form.name, shape, size), "shape": shape,
                            "centre": list(parse_centre_cm(form.centre_cm)), "period": period}
    if shape == "line":
        direction = DIRECTION_VECTORS.get(form.direction)
        if direction is None:
            raise FormError(words.DIRECTION_LABEL,
                            f"{form.direction!r}: choose one of {', '.join(DIRECTION_VECTORS)}")
        body |= {"length": size / 100.0, "direction": list(direction)}
        return body
    if form.plane not in words.PLANES:
        raise FormError(words.PLANE_LABEL, f"{form.plane!r}: choose one of {', '.join(words.PLANES)}")
    body["plane"] = form.plane
    if form.plane == "tilted":
        tilt = parse_number(form.tilt_deg, words.TILT_LABEL, "deg")
        if not -90 <= tilt <= 90:
            raise FormError(words.TILT_LABEL, f"must be between -90 and 90 deg, got {tilt:g}")
        body["tilt_deg"] = tilt
    body["radius" if shape == "circle" else "size"] = size / 100.0
    return body


#: The service's field names -> the form's labels (for a refusal of the parsed body).
_FIELD_LABELS = {"radius": words.SIZE_LABEL, "length": words.SIZE_LABEL, "size": words.SIZE_LABEL,
                 "centre": words.CENTRE_LABEL, "period": words.DESIGN_PERIOD_LABEL,
                 "tilt_deg": words.TILT_LABEL, "plane": words.PLANE_LABEL,
                 "direction": words.DIRECTION_LABEL, "name": words.NAME_LABEL,
                 "shape": words.SHAPE_LABEL}


def parse_exercise_form(form: ExerciseForm) -> Exercise:
    """The exercise spec (`motions.exercises.parse_exercise`) of a design form; FormError
    naming the form's field when the form or the spec's own checks refuse a value."""
    from pydantic import ValidationError

    from motions.exercises import parse_exercise

    body = exercise_body(form)
    try:
        return parse_exercise(body)
    except ValidationError as exc:
        first = exc.errors()[0] if exc.errors() else {}
        loc = [p for p in first.get("loc", ()) if p not in SHAPE_NAMES.values()]
        field = _FIELD_LABELS.get(str(loc[0]) if loc else "", words.DESIGN_FOLDER)
        raise FormError(field, str(first.get("msg", "not accepted"))) from None
