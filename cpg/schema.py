"""The frame/recording schema: the named fields of one sample of a run, in their one order.

Every producer and reader of samples spells them from here: the service's stream frames
(`server.frame.Frame`: the JSON object's keys), its recording (`server.runtime.reader`: the CSV
header) and the report's reader of it (`server.therapy.report`), the robot-side client
(`icpg.client.ReferenceFrame`) and the experiments' CSV files (`experiments.rehab`).

A field is a scalar, a text, a joint vector (n,) or a point (3,). In a CSV header a scalar or a
text is one column named as the field; a joint vector one column per joint,
`<name><sep><joint>` (the service: `q_<joint name>`; the experiments: `q1..qn`); a point one
column per axis, `<name>_x, <name>_y, <name>_z`.

Pure Python and numpy, like the CSV writer it feeds (`cpg.csvtable`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from cpg.csvtable import Column

#: what one sample of a field holds: a number, a string, one number per joint (n,), x y z (3,)
Shape = Literal["scalar", "text", "joints", "point"]

#: the axis suffixes of a point's CSV columns
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Field:
    """One named field of a sample: its name (JSON key, CSV column stem), shape and unit."""

    name: str
    shape: Shape
    unit: str = ""

    @property
    def is_array(self) -> bool:
        """Held as an array per sample (a joint vector or a point)."""
        return self.shape in ("joints", "point")

    def columns(self, joints: Sequence[str], sep: str = "_") -> list[str]:
        """Its CSV column names: one per joint of `joints` (labels: names or numbers) for a joint
        vector, one per axis for a point, else the name."""
        if self.shape == "joints":
            return [f"{self.name}{sep}{j}" for j in joints]
        if self.shape == "point":
            return [f"{self.name}_{a}" for a in AXES]
        return [self.name]


SEQ = Field("seq", "scalar")                 # loop tick counter
T = Field("t", "scalar", "s")                # CPG time
PHASE = Field("phase", "scalar", "s")        # CPG phase phi
MOTION = Field("motion", "text")             # name of the desired motion
PERIOD = Field("period", "scalar", "s")      # period it is played at (none for a posture)
Q = Field("q", "joints", "rad")              # reference position
DQ = Field("dq", "joints", "rad/s")          # reference velocity
DDQ = Field("ddq", "joints", "rad/s^2")      # reference acceleration
EE = Field("ee", "point", "m")               # end effector of the reference posture
MQ = Field("mq", "joints", "rad")            # measured position
MDQ = Field("mdq", "joints", "rad/s")        # measured velocity
STATUS = Field("status", "text")             # ok | held | fault | stale | dead
LYAPUNOV = Field("lyapunov", "scalar")       # the oscillator's Lyapunov value (0 on the cycle)
STATION = Field("station", "text")           # still | moving | stopped | settling | fault
SETTLED = Field("settled", "scalar")         # 1 once the output is on the motion's cycle, 0 joining it
PROGRAM = Field("program", "scalar")         # the program being played (its history row; 0 none)
SET = Field("set", "scalar")                 # its set being played, from 1 (0: none, a rest)
REPS = Field("reps", "scalar")               # repetitions of that set so far, counted once settled

#: a frame of the stream, in the order of its JSON object's keys
FRAME = (SEQ, T, PHASE, MOTION, PERIOD, Q, DQ, DDQ, EE, MQ, MDQ, STATUS, LYAPUNOV, STATION)
#: a row of the service's recording, in the order of its CSV columns
RECORDING = (T, PHASE, MOTION, PERIOD, Q, DQ, DDQ, EE, MQ, MDQ, SETTLED, PROGRAM, SET, REPS)
#: recording fields a file may lack (written by an older version): read as OPTIONAL_DEFAULTS
OPTIONAL_DEFAULTS = {SETTLED.name: 1.0, PROGRAM.name: 0.0, SET.name: 0.0, REPS.name: float("nan")}

#: the names of a frame's fields (JSON keys, in order) and of those held as arrays
FRAME_KEYS = tuple(f.name for f in FRAME)
FRAME_ARRAYS = tuple(f.name for f in FRAME if f.is_array)


def header(fields: Sequence[Field], joints: Sequence[str], sep: str = "_") -> list[str]:
    """The CSV header of `fields` for the joints labelled `joints` (see `Field.columns`)."""
    return [name for f in fields for name in f.columns(joints, sep)]


def table(fields: Sequence[Field], values: Mapping[str, np.ndarray | Sequence[str]], joints: Sequence[str],
          sep: str = "_", formats: Mapping[str, str] | None = None) -> list[Column]:
    """CSV columns of `fields` for `cpg.csvtable.write_csv`.

    values: per field name, its N samples: (N,) for a scalar or a text, (N, n) for a joint
    vector, (N, 3) for a point. formats: per field name, the number format (default ".10g"; a
    text is written as it is).
    """
    formats = formats or {}
    out: list[Column] = []
    for f in fields:
        v = values[f.name]
        fmt = "" if f.shape == "text" else formats.get(f.name, ".10g")
        if f.is_array:
            matrix = np.asarray(v)
            out += [Column(name, matrix[:, k], fmt) for k, name in enumerate(f.columns(joints, sep))]
        else:
            out.append(Column(f.name, v, fmt))
    return out
