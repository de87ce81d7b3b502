"""The biped's gait library on disk: one JSON file per motion under `experiments/biped/library/`.

    from experiments.biped.catalog import load_gaits
    gaits = load_gaits()                 # name -> GaitEntry, in timeline order
    gaits["walk_L50_T2"].motion          # cpg.FourierMotion, nominal period 2 T (one stride)
    gaits.by_step(0.5, 2.0)              # the same entry by (step length m, step time s)

Files are written by `icpg scenario biped-gaits` (experiments.biped.build).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from experiments.biped import model as M

FORMAT = 1
DEFAULT_DIRECTORY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "library")


@dataclass(frozen=True)
class GaitEntry:
    """One library motion.

    Attributes:
        name: e.g. "walk_L50_T2" or "standing".
        kind: "periodic" (a gait, one stride) or "posture".
        step_length, step_time: m and s (0 and None for the posture).
        nominal_period: stride period 2 T (s), None for the posture.
        motion: the `cpg.FourierMotion` / `cpg.ConstantMotion` (rad, joint order JOINT_NAMES).
        design: the design parameters and the checks of the fitted gait (see gait.evaluate_design).
    """

    name: str
    kind: Literal["periodic", "posture"]
    step_length: float
    step_time: float | None
    nominal_period: float | None
    description: str
    motion: object
    design: dict = field(default_factory=dict)


class GaitLibrary(dict):
    """name -> GaitEntry; `get` and `[]` on an unknown name list the valid ones."""

    def __missing__(self, name):
        raise KeyError(f"no biped motion {name!r}; valid: {', '.join(self)}")

    def by_step(self, step_length: float, step_time: float) -> GaitEntry:
        """The gait with this step length (m) and step time (s)."""
        for e in self.values():
            if e.kind == "periodic" and abs(e.step_length - step_length) < 1e-9 and abs(e.step_time - step_time) < 1e-9:
                return e
        pairs = [f"{e.step_length:g} m / {e.step_time:g} s" for e in self.values() if e.kind == "periodic"]
        raise KeyError(f"no gait with step length {step_length:g} m and step time {step_time:g} s; valid: {', '.join(pairs)}")


def record_of(name: str, kind: str, description: str, motion, step_length: float, step_time: float | None,
              design: dict) -> dict:
    """The JSON record for one motion."""
    off, cos, sin = motion.coefficients()
    return {
        "format": FORMAT, "name": name, "robot": "biped", "description": description, "kind": kind,
        "joint_names": list(M.JOINT_NAMES),
        "step_length": float(step_length), "step_time": None if step_time is None else float(step_time),
        "nominal_period": None if kind == "posture" else float(motion.period),
        "harmonics": int(cos.shape[1]) if kind == "periodic" else 0,
        "offset": [float(x) for x in off],
        "cos": [[float(x) for x in row] for row in cos] if kind == "periodic" else [[] for _ in off],
        "sin": [[float(x) for x in row] for row in sin] if kind == "periodic" else [[] for _ in off],
        "design": design,
    }


def entry_of(record: dict, source: str = "record") -> GaitEntry:
    """Validate one record and build its entry (one clear error naming the file and key)."""
    from cpg import ConstantMotion, FourierMotion

    required = ("format", "name", "robot", "kind", "joint_names", "offset", "cos", "sin", "step_length")
    for key in required:
        if key not in record:
            raise ValueError(f"{source}: missing key {key!r}")
    if record["format"] != FORMAT:
        raise ValueError(f"{source}: format is {record['format']!r}; this reader knows {FORMAT}")
    if record["robot"] != "biped":
        raise ValueError(f"{source}: robot is {record['robot']!r}, not 'biped'")
    if list(record["joint_names"]) != list(M.JOINT_NAMES):
        raise ValueError(f"{source}: joint_names is {record['joint_names']}; expected {list(M.JOINT_NAMES)}")
    kind = record["kind"]
    if kind == "periodic":
        motion = FourierMotion(offset=record["offset"], cos=np.array(record["cos"]), sin=np.array(record["sin"]),
                               period=float(record["nominal_period"]), name=record["name"])
    elif kind == "posture":
        motion = ConstantMotion(position=record["offset"], name=record["name"])
    else:
        raise ValueError(f"{source}: kind is {kind!r}; allowed: 'periodic', 'posture'")
    return GaitEntry(record["name"], kind, float(record["step_length"]), record.get("step_time"),
                     record.get("nominal_period"), record.get("description", ""), motion, record.get("design", {}))


def load_gaits(directory: str | None = None) -> GaitLibrary:
    """Read every *.json of the biped library (default experiments/biped/library), ordered by
    the `order` key of each design (timeline order), the posture last."""
    from motions.library import read_json_records

    directory = DEFAULT_DIRECTORY if directory is None else directory
    entries = [entry_of(record, path) for path, record in read_json_records(directory, "biped")]
    entries.sort(key=lambda e: (e.kind == "posture", e.design.get("order", 0), e.name))
    return GaitLibrary((e.name, e) for e in entries)
