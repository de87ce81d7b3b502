"""Task-space paths for the end effector: what a therapist describes, in metres and seconds.

Every path is closed and periodic in its phase tau (s) with period P: `points(tau, period)`
returns positions of shape (N, 3) in m, world frame, with points(tau + P) = points(tau).

- `CirclePath`: centre, radius, plane normal; travelled at constant speed.
- `LinePath`: from `start` to `end` and back, s(tau) = (1 - cos(2 pi tau / P)) / 2, so the
  speed is zero at both ends and the path is smooth (C-infinity) and periodic.
- `WaypointPath`: a closed curve through waypoints (inline or a CSV file of x,y,z rows in m),
  a periodic cubic spline in chord length, travelled at constant parameter speed.
- `PointPath`: one position (a constant posture).

The pydantic models validate a spec once; a bad value raises one error naming the key.
"""

from __future__ import annotations

import csv
import math
import os
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

Vector3 = tuple[float, float, float]


def _unit(v, key: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if not norm > 1e-12:
        raise ValueError(f"{key} must be a non-zero vector, got {v.tolist()}")
    return v / norm


class _PathBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @property
    def periodic(self) -> bool:
        return True

    def points(self, tau, period: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class CirclePath(_PathBase):
    """A circle of `radius` (m) about `centre` (m) in the plane orthogonal to `normal`.

    The start point (tau = 0) is centre + radius * u, with u the in-plane direction closest to
    `start_direction`; the circle is travelled counter-clockwise about `normal` (right-hand rule)
    unless `clockwise`.
    """

    type: Literal["circle"] = "circle"
    centre: Vector3
    radius: float = Field(gt=0, le=2.0)
    normal: Vector3 = (0.0, 0.0, 1.0)
    start_direction: Vector3 = (1.0, 0.0, 0.0)
    clockwise: bool = False

    @model_validator(mode="after")
    def _plane(self) -> "CirclePath":
        n = _unit(self.normal, "circle.normal")
        d = np.asarray(self.start_direction, dtype=np.float64)
        u = d - (d @ n) * n
        if not np.linalg.norm(u) > 1e-9:
            raise ValueError("circle.start_direction must not be parallel to circle.normal")
        return self

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, n): orthonormal, u to the start point, v = n x u the direction of travel at tau = 0."""
        n = _unit(self.normal, "circle.normal")
        d = np.asarray(self.start_direction, dtype=np.float64)
        u = _unit(d - (d @ n) * n, "circle.start_direction")
        v = np.cross(n, u)
        return u, (-v if self.clockwise else v), n

    def points(self, tau, period: float) -> np.ndarray:
        tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
        u, v, _ = self.basis()
        theta = 2.0 * math.pi * tau / period
        return np.asarray(self.centre) + self.radius * (np.outer(np.cos(theta), u) + np.outer(np.sin(theta), v))


class LinePath(_PathBase):
    """A straight segment from `start` to `end` (m), travelled there and back once per period."""

    type: Literal["line"] = "line"
    start: Vector3
    end: Vector3

    @model_validator(mode="after")
    def _length(self) -> "LinePath":
        if not np.linalg.norm(np.subtract(self.end, self.start)) > 1e-6:
            raise ValueError("line.start and line.end must be at least 1 micrometre apart")
        return self

    def points(self, tau, period: float) -> np.ndarray:
        tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
        s = 0.5 * (1.0 - np.cos(2.0 * math.pi * tau / period))
        a, b = np.asarray(self.start), np.asarray(self.end)
        return a + np.outer(s, b - a)


class WaypointPath(_PathBase):
    """A closed path through `waypoints` (m), or through the rows of `csv` (x,y,z per row, m).

    `csv` is relative to the spec file's folder; when both are given, `waypoints` wins (the
    builder stores the points inline in the library so it is self-contained). The curve is a
    periodic cubic spline in chord length (C2); the last waypoint joins the first.
    """

    type: Literal["waypoints"] = "waypoints"
    waypoints: tuple[Vector3, ...] | None = None
    csv: str | None = None

    @model_validator(mode="after")
    def _enough(self) -> "WaypointPath":
        if self.waypoints is None and self.csv is None:
            raise ValueError("waypoints path needs 'waypoints' (a list of [x, y, z]) or 'csv' (a file name)")
        if self.waypoints is not None:
            _check_waypoints(np.asarray(self.waypoints, dtype=np.float64))
        return self

    def resolved(self, base_dir: str | None) -> "WaypointPath":
        """This path with `waypoints` filled from the CSV file (relative to `base_dir`)."""
        if self.waypoints is not None:
            return self
        path = self.csv if os.path.isabs(self.csv) or base_dir is None else os.path.join(base_dir, self.csv)
        return WaypointPath(waypoints=tuple(map(tuple, read_waypoints_csv(path))), csv=self.csv)

    def _spline(self):
        from scipy.interpolate import CubicSpline

        if self.waypoints is None:
            raise ValueError("waypoints path: call resolved(base_dir) first to read the CSV file")
        pts = np.asarray(self.waypoints, dtype=np.float64)
        closed = np.vstack([pts, pts[:1]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
        return CubicSpline(s, closed, bc_type="periodic"), float(s[-1])

    def points(self, tau, period: float) -> np.ndarray:
        tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
        spline, length = self._spline()
        return spline(np.mod(tau / period, 1.0) * length)


class PointPath(_PathBase):
    """One end-effector position (m): a constant posture."""

    type: Literal["point"] = "point"
    position: Vector3

    @property
    def periodic(self) -> bool:
        return False

    def points(self, tau, period: float | None = None) -> np.ndarray:
        tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
        return np.tile(np.asarray(self.position, dtype=np.float64), (tau.shape[0], 1))


TaskPath = Annotated[Union[CirclePath, LinePath, WaypointPath, PointPath], Field(discriminator="type")]


def _check_waypoints(pts: np.ndarray) -> None:
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"waypoints must be rows of [x, y, z] in m, got an array of shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        row = int(np.argwhere(~np.isfinite(pts))[0][0])
        raise ValueError(f"waypoint {row} is {pts[row].tolist()}; every coordinate must be a finite number (m)")
    if pts.shape[0] < 3:
        raise ValueError(f"a closed waypoint path needs at least 3 waypoints, got {pts.shape[0]}")
    closed = np.vstack([pts, pts[:1]])
    gaps = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    k = int(np.argmin(gaps))
    if not gaps[k] > 1e-6:
        raise ValueError(
            f"waypoints {k} and {(k + 1) % pts.shape[0]} coincide ({closed[k].tolist()}); "
            "consecutive waypoints must differ (the path closes by itself: do not repeat the first one)"
        )


def read_waypoints_csv(path: str) -> np.ndarray:
    """Read a waypoint CSV: one `x,y,z` row per waypoint in m; an optional header row `x,y,z`.

    Returns shape (N, 3). Raises ValueError naming the file and line of a bad row.
    """
    rows: list[list[float]] = []
    with open(path, newline="") as fh:
        for line_no, row in enumerate(csv.reader(fh), start=1):
            cells = [c.strip() for c in row if c.strip() != ""]
            if not cells or cells[0].startswith("#"):
                continue
            if line_no == 1 and [c.lower() for c in cells] == ["x", "y", "z"]:
                continue
            if len(cells) != 3:
                raise ValueError(f"{path}:{line_no}: expected 3 values x,y,z (m), got {len(cells)}: {row}")
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                raise ValueError(f"{path}:{line_no}: {row} is not three numbers x,y,z (m)") from None
    pts = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    try:
        _check_waypoints(pts)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return pts
