"""The exercise forms: the spec models (a shape, its size, centre, plane and period), their
task-space paths and a one-line description in plain words.

Planes (world frame; x forward from the robot, y lateral, z up):

- "horizontal": spanned by e1 = x and e2 = y (normal +z).
- "vertical": the plane x = const facing the robot, spanned by e1 = z and e2 = y.
- "tilted": the horizontal plane turned about the lateral y axis by `tilt_deg`: e1 =
  (cos t, 0, sin t), e2 = y; tilt 0 is horizontal, 90 is vertical, a positive tilt raises the
  far (+x) side.

Shapes, with theta = 2 pi tau / period:

- circle: centre + radius (cos theta e1 + sin theta e2), constant speed.
- line: from centre - length/2 d to centre + length/2 d and back (`motions.paths.LinePath`:
  zero speed at both ends), d the unit `direction`.
- figure_eight: a lemniscate of Gerono, centre + size/2 sin(theta) e2 + size/4 sin(2 theta) e1:
  `size` wide along e2 (lateral), size/2 along e1, crossing itself at the centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

if TYPE_CHECKING:
    from motions.paths import CirclePath, LinePath

Vector3 = tuple[float, float, float]
Plane = Literal["horizontal", "vertical", "tilted"]

#: Default IK samples per period (as the library's specs).
DEFAULT_SAMPLES = 256
#: Default end-effector fit tolerance (mm), as the library's specs.
DEFAULT_TOLERANCE_MM = 0.05


class _ExerciseBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str = Field(pattern=r"^[a-z][a-z0-9_]{0,63}$", description="motion name (lower case, digits, _)")
    robot: str = Field(default="iiwa", description="robot profile (motions.robots.ROBOTS)")
    centre: Vector3 = Field(description="centre of the shape [x, y, z] in m, world frame")
    period: float = Field(gt=0, le=600, description="nominal period (s): one repetition")
    samples: int = Field(default=DEFAULT_SAMPLES, ge=32, le=4096, description="IK samples per period")
    tolerance_mm: float = Field(default=DEFAULT_TOLERANCE_MM, gt=0, le=10, description="end-effector fit tolerance (mm)")
    max_harmonics: int = Field(default=40, ge=1, le=500)


class _PlanarBase(_ExerciseBase):
    plane: Plane = Field(description="horizontal | vertical | tilted")
    tilt_deg: float | None = Field(default=None, ge=-90, le=90,
                                   description="tilt of a 'tilted' plane about the lateral y axis (deg)")

    @model_validator(mode="after")
    def _tilt(self):
        if self.plane == "tilted" and self.tilt_deg is None:
            raise ValueError("plane 'tilted' needs tilt_deg (deg, -90..90; 0 is horizontal, 90 vertical)")
        if self.plane != "tilted" and self.tilt_deg is not None:
            raise ValueError(f"tilt_deg applies only to plane 'tilted', not {self.plane!r}: remove it or set plane to 'tilted'")
        return self

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e1, e2, n): the plane's orthonormal in-plane axes and normal n = e1 x e2 (see the module doc)."""
        return plane_basis(self.plane, self.tilt_deg)


class CircleExercise(_PlanarBase):
    """A circle of `radius` (m) about `centre` in `plane`, one turn per period at constant speed."""

    shape: Literal["circle"] = "circle"
    radius: float = Field(gt=0, le=0.5, description="radius (m)")


class LineExercise(_ExerciseBase):
    """A straight reach of `length` (m) through `centre` along `direction`, there and back per period."""

    shape: Literal["line"] = "line"
    length: float = Field(gt=0, le=1.0, description="length (m)")
    direction: Vector3 = Field(description="direction [x, y, z] (any non-zero length)")

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v: Vector3) -> Vector3:
        if not float(np.linalg.norm(v)) > 1e-9:
            raise ValueError("direction must be a non-zero vector [x, y, z]")
        return v


class FigureEightExercise(_PlanarBase):
    """A figure-eight `size` (m) wide (lateral axis e2) and size/2 high (e1), centred at `centre`."""

    shape: Literal["figure_eight"] = "figure_eight"
    size: float = Field(gt=0, le=1.0, description="overall width (m)")


#: a validated exercise form, one of the three shapes
Exercise = Union[CircleExercise, LineExercise, FigureEightExercise]
ExerciseSpec = Annotated[Exercise, Field(discriminator="shape")]
EXERCISE_SPEC = TypeAdapter(ExerciseSpec)


def parse_exercise(data: dict) -> Exercise:
    """Validate a form/JSON body into a spec. Raises pydantic.ValidationError (each error names its field)."""
    return EXERCISE_SPEC.validate_python(data)


def plane_basis(plane: str, tilt_deg: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e1, e2, n) of a plane, each (3,): see the module docstring."""
    if plane == "horizontal":
        t = 0.0
    elif plane == "vertical":
        t = math.pi / 2
    elif plane == "tilted":
        if tilt_deg is None:
            raise ValueError("plane 'tilted' needs tilt_deg")
        t = math.radians(tilt_deg)
    else:
        raise ValueError(f"plane is {plane!r}; allowed: 'horizontal', 'vertical', 'tilted'")
    e1 = np.array([math.cos(t), 0.0, math.sin(t)])
    e2 = np.array([0.0, 1.0, 0.0])
    return e1, e2, np.cross(e1, e2)


@dataclass(frozen=True)
class FigureEightPath:
    """centre + size/2 sin(theta) e2 + size/4 sin(2 theta) e1, theta = 2 pi tau / period (m)."""

    centre: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    size: float

    def points(self, tau, period: float) -> np.ndarray:
        """(N, 3) m at phases tau (N,) s."""
        tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
        theta = 2.0 * math.pi * tau / period
        return (self.centre + np.outer(0.5 * self.size * np.sin(theta), self.e2)
                + np.outer(0.25 * self.size * np.sin(2.0 * theta), self.e1))


def task_path(spec: Exercise) -> CirclePath | LinePath | FigureEightPath:
    """The spec's task-space path: an object with points(tau (N,) s, period s) -> (N, 3) m."""
    from motions.paths import CirclePath, LinePath

    centre = np.asarray(spec.centre, dtype=np.float64)
    if isinstance(spec, CircleExercise):
        e1, e2, n = spec.basis()
        return CirclePath(centre=tuple(centre), radius=spec.radius, normal=tuple(n), start_direction=tuple(e1))
    if isinstance(spec, LineExercise):
        d = np.asarray(spec.direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        half = 0.5 * spec.length * d
        return LinePath(start=tuple(centre - half), end=tuple(centre + half))
    if isinstance(spec, FigureEightExercise):
        e1, e2, _ = spec.basis()
        return FigureEightPath(centre=centre, e1=e1, e2=e2, size=float(spec.size))
    raise TypeError(f"not an exercise spec: {type(spec).__name__}")


def _plane_words(spec: CircleExercise | FigureEightExercise) -> str:
    if spec.plane == "tilted":
        return f"in a plane tilted {spec.tilt_deg:g} deg"
    return f"in the {spec.plane} plane"


#: how `describe` names the period, after the shape (a report names the period on its own)
PERIOD_WORDS = ", one repetition every"


def describe(spec: Exercise) -> str:
    """One line in plain words, e.g. "circle of radius 7 cm in a plane tilted 30 deg around (60, 0, 50) cm, 8 s"."""
    c = ", ".join(f"{100 * v:g}" for v in spec.centre)
    if isinstance(spec, CircleExercise):
        what = f"circle of radius {100 * spec.radius:g} cm {_plane_words(spec)}"
    elif isinstance(spec, LineExercise):
        d = np.asarray(spec.direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        what = f"line of {100 * spec.length:g} cm along ({', '.join(f'{v:.2f}' for v in d)}), there and back"
    else:
        what = f"figure-eight {100 * spec.size:g} cm wide {_plane_words(spec)}"
    return f"{what} around ({c}) cm{PERIOD_WORDS} {spec.period:g} s"
