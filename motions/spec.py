"""Motion spec files: the declarative, task-space description of one library motion.

A spec is a JSON file under `motions/specs/<robot>/NAME.json`:

    {
      "name": "horizontal_circle",
      "robot": "iiwa",
      "description": "10 cm circle in the horizontal plane",
      "period": 10.0,                      # nominal period (s); omit for a "point" (posture)
      "path": {"type": "circle", "centre": [0.6, 0.0, 0.5], "radius": 0.1, "normal": [0, 0, 1]},
      "tool_rpy_deg": [180, 0, 180],       # optional; default: the robot's tool orientation
      "samples": 256,                      # optional: IK samples per period
      "tolerance_mm": 0.05,                # optional: end-effector fit tolerance
      "max_harmonics": 40,                 # optional
      "order": 1                           # optional: listing order (then by name); default 100
    }

Path types: circle, line, waypoints (inline or CSV), point; see `motions.paths`.
"""

from __future__ import annotations

import json
import os

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from motions.paths import TaskPath


class MotionSpec(BaseModel):
    """One motion, as the therapist describes it (m, s, deg)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=r"^[a-z][a-z0-9_]{0,63}$")
    robot: str
    description: str = ""
    period: float | None = Field(default=None, gt=0, le=600)
    path: TaskPath
    tool_rpy_deg: tuple[float, float, float] | None = None
    samples: int = Field(default=256, ge=32, le=4096)
    tolerance_mm: float = Field(default=0.05, gt=0)
    max_harmonics: int = Field(default=40, ge=1, le=500)
    order: int = Field(default=100, ge=0, le=10_000)

    @model_validator(mode="after")
    def _period_matches_kind(self) -> "MotionSpec":
        if self.path.periodic and self.period is None:
            raise ValueError(f"a {self.path.type} path needs a nominal 'period' in s")
        if not self.path.periodic and self.period is not None:
            raise ValueError("a point (posture) has no period; remove 'period'")
        return self

    @property
    def kind(self) -> str:
        """'periodic' or 'posture'."""
        return "periodic" if self.path.periodic else "posture"


def _one_line(exc: ValidationError, source: str) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        parts.append(f"{loc or '(spec)'}: {err['msg']}")
    return f"{source}: " + "; ".join(parts)


def load_spec(path: str) -> MotionSpec:
    """Read and validate one spec file. Raises ValueError naming the file and the bad key."""
    with open(path) as fh:
        try:
            raw = json.load(fh)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
    try:
        return MotionSpec.model_validate(raw)
    except ValidationError as exc:
        raise ValueError(_one_line(exc, path)) from None


def spec_dir(robot: str) -> str:
    """The packaged spec folder for `robot`."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "specs", robot)


def load_specs(directory: str, robot: str | None = None) -> list[tuple[str, MotionSpec]]:
    """All specs in `directory` (sorted by file name) as (path, spec); checks robot and unique names."""
    if not os.path.isdir(directory):
        raise ValueError(f"spec folder {directory} does not exist")
    out: list[tuple[str, MotionSpec]] = []
    seen: dict[str, str] = {}
    for fname in sorted(os.listdir(directory)):
        if not fname.endswith(".json"):
            continue
        path = os.path.join(directory, fname)
        spec = load_spec(path)
        if robot is not None and spec.robot != robot:
            raise ValueError(f"{path}: robot is {spec.robot!r} but this folder is for {robot!r}")
        if spec.name in seen:
            raise ValueError(f"{path}: motion name {spec.name!r} is already used by {seen[spec.name]}")
        seen[spec.name] = path
        out.append((path, spec))
    return out
