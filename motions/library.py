"""The motion library: the generated JSON files under motions/library/<robot>/, loaded by name.

    lib = load_library("iiwa")
    lib.names                      # ['horizontal_circle', 'vertical_circle', 'centre', ...]
    entry = lib.get("horizontal_circle")
    entry.motion                   # cpg.FourierMotion (a posture: cpg.ConstantMotion)
    entry.t_min                    # shortest feasible period (s) under the robot's limits
    entry.task_path(period=7.0)    # (200, 3) desired end-effector points (m)

Loading needs neither Pinocchio nor the robot model: the files are self-contained.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError

from cpg import ConstantMotion, CPGError, FourierMotion
from motions.paths import PointPath, TaskPath

LIBRARY_FORMAT = 1
_TASK = TypeAdapter(TaskPath)


class LibraryRecord(BaseModel):
    """Schema of one generated library file (see motions.build)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal[1]
    name: str
    robot: str
    description: str
    kind: Literal["periodic", "posture"]
    order: int
    joint_names: list[str]
    nominal_period: float | None
    harmonics: int
    offset: list[float]
    cos: list[list[float]]
    sin: list[list[float]]
    fit_error_mm: float
    orientation_error_deg: float
    t_min: float
    max_speed_deg_s: list[float]
    tool_rpy_deg: list[float]
    task: dict
    samples: int
    tolerance_mm: float


@dataclass(frozen=True)
class MotionEntry:
    """One library motion.

    Attributes:
        name, robot, description: labels.
        kind: "periodic" or "posture". order: listing order (lower first).
        nominal_period: P (s) of the fitted series; None for a posture.
        t_min: shortest feasible period (s): any period strictly above it keeps |dq| < v_max.
        motion: cpg.FourierMotion (periodic) or cpg.ConstantMotion (posture), n joints, rad.
        joint_names: list of n joint names.
        harmonics: number of Fourier harmonics. fit_error_mm: max end-effector fit error (mm).
        max_speed_deg_s: (n,) peak joint speeds at the nominal period (deg/s).
        task: the task-space path (a motions.paths model; m).
        record: the raw library record.
    """

    name: str
    robot: str
    description: str
    kind: str
    order: int
    nominal_period: float | None
    t_min: float
    motion: FourierMotion
    joint_names: list[str]
    harmonics: int
    fit_error_mm: float
    max_speed_deg_s: np.ndarray
    task: object
    record: dict = field(repr=False)

    @property
    def periodic(self) -> bool:
        return self.kind == "periodic"

    def task_path(self, period: float | None = None, count: int = 200) -> np.ndarray:
        """Desired end-effector points (count, 3) m at phases phi_k = k T / count, played at period T.

        T defaults to the nominal period. A posture returns its one point repeated.
        """
        if count < 1:
            raise ValueError(f"count is {count}; it must be >= 1")
        if not self.periodic:
            return self.task.points(np.zeros(count))
        T = self.nominal_period if period is None else float(period)
        if not (math.isfinite(T) and T > 0):
            raise ValueError(f"period is {period!r}; it must be a finite number > 0 s")
        phis = np.arange(count) * (T / count)
        # f(phi) = f_n(P phi / T): the path at period T is the nominal path at phase P phi / T
        return self.task.points(phis * (self.nominal_period / T), self.nominal_period)

    def check_period(self, period: float) -> None:
        """Raise ValueError unless `period` (s) is allowed: finite and strictly above t_min."""
        if not self.periodic:
            raise ValueError(f"motion {self.name!r} is a posture; it has no period")
        if not (math.isfinite(period) and period > self.t_min):
            raise ValueError(
                f"period {period!r} s is not allowed for motion {self.name!r}: it must be > T_min = {self.t_min:.3f} s"
            )


def entry_from_record(record: dict, source: str = "record") -> MotionEntry:
    """Validate a library record dict and build its MotionEntry. Raises ValueError naming `source`."""
    try:
        rec = LibraryRecord.model_validate(record)
        task = _TASK.validate_python(rec.task)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise ValueError(f"{source}: {loc}: {first['msg']}") from None
    try:
        motion = _motion(rec, task, source)
    except CPGError as exc:
        raise ValueError(f"{source}: {exc}") from None
    return MotionEntry(
        name=rec.name, robot=rec.robot, description=rec.description, kind=rec.kind, order=rec.order,
        nominal_period=rec.nominal_period, t_min=rec.t_min, motion=motion, joint_names=list(rec.joint_names),
        harmonics=rec.harmonics, fit_error_mm=rec.fit_error_mm,
        max_speed_deg_s=np.asarray(rec.max_speed_deg_s), task=task, record=dict(record),
    )


def _motion(rec: LibraryRecord, task, source: str) -> FourierMotion:
    n = len(rec.joint_names)
    if len(rec.offset) != n:
        raise ValueError(f"{source}: offset has {len(rec.offset)} values for {n} joints")
    if rec.kind == "posture":
        if not isinstance(task, PointPath):
            raise ValueError(f"{source}: a posture's task must be a point, got {task.type!r}")
        motion: FourierMotion = ConstantMotion(rec.offset, name=rec.name)
    else:
        if rec.nominal_period is None:
            raise ValueError(f"{source}: a periodic motion needs nominal_period")
        motion = FourierMotion(rec.offset, rec.cos, rec.sin, period=rec.nominal_period, name=rec.name)
        if motion.harmonics != rec.harmonics:
            raise ValueError(f"{source}: harmonics is {rec.harmonics} but the coefficients have {motion.harmonics}")
    return motion


class Library:
    """The motions of one robot, by name.

    Attributes:
        robot: robot name. directory: where the files were read.
        names: motion names in listing order (each spec's `order`, then by name): for the iiwa the
            paper's horizontal_circle, vertical_circle and centre come first.
    """

    def __init__(self, robot: str, entries: list[MotionEntry], directory: str | None = None):
        self.robot = robot
        self.directory = directory
        self._entries = {e.name: e for e in sorted(entries, key=lambda e: (e.order, e.name))}

    @property
    def names(self) -> list[str]:
        return list(self._entries)

    def get(self, name: str) -> MotionEntry:
        """The entry called `name`. Raises KeyError listing the valid names."""
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"unknown motion {name!r} for robot {self.robot!r}; valid motions: {', '.join(self.names)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self):
        return iter(self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Library({self.robot!r}, names={self.names})"


def default_directory(robot: str) -> str:
    """motions/library/<robot> inside the package."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "library", robot)


def load_library(robot: str = "iiwa", directory: str | None = None) -> Library:
    """Read every library file of `robot` (default folder motions/library/<robot>).

    Raises:
        FileNotFoundError: no library folder or no files (run `icpg motions build --robot R`).
        ValueError: a malformed file (names the file and the key), or a file for another robot.
    """
    directory = default_directory(robot) if directory is None else directory
    entries = []
    for path, record in read_json_records(directory, robot):
        entry = entry_from_record(record, path)
        if entry.robot != robot:
            raise ValueError(f"{path}: motion {entry.name!r} is for robot {entry.robot!r}, not {robot!r}")
        entries.append(entry)
    return Library(robot, entries, directory)


def read_json_records(directory: str, robot: str) -> list[tuple[str, dict]]:
    """(path, parsed JSON) of every *.json in a generated library folder, in file-name order.

    Raises:
        FileNotFoundError: no such folder, or no *.json in it (naming the build command to run).
        ValueError: a file that is not valid JSON (naming the file).
    """
    hint = f"run `icpg motions build --robot {robot}`"
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"no motion library for robot {robot!r} at {directory}; {hint}")
    records = []
    for fname in sorted(os.listdir(directory)):
        if not fname.endswith(".json"):
            continue
        path = os.path.join(directory, fname)
        with open(path) as fh:
            try:
                records.append((path, json.load(fh)))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not records:
        raise FileNotFoundError(f"motion library folder {directory} has no *.json files; {hint}")
    return records
