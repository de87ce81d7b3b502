"""Reading a session's recording: the service's recording CSV -> a `Recording` of numpy arrays.

The CSV is the recording of `cpg.schema` (`schema.RECORDING`) as the service writes it: a header
row t, phase, motion, period, q_<joint>..., dq_..., ddq_..., ee_x, ee_y, ee_z, mq_..., mdq_...,
then one row per sample; plain cells (no quoting), an empty cell a missing value (a posture's
period, a joint not measured). The numbers are read by numpy's CSV parser (`np.loadtxt`, the
nearest double of each cell): the service writes them to a fixed precision
(`server.runtime.recording_format`: joint and hand values to 7 significant digits, t, phase and
the other scalars to 10), a file of an older version with `repr` (read back bit for bit).

A session's `t` is seconds since its start (a file of an older version: the CPG time); the
report needs nothing else. The CPG time of each row, to set beside the history's CPG times, is
`server.therapy.recorder.TimeBase.read(path).cpg_times(rec.t)` (the `recording.json` beside it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields

import numpy as np

from cpg import schema
from server.runtime.reader import HOLD_MOTION, REST_MOTION

#: the header's prefix of a joint's reference position column: q_<joint>
_JOINT_PREFIX = f"{schema.Q.name}_"


@dataclass(frozen=True)
class Recording:
    """A session's samples, oldest first.

    Attributes:
        joint_names: the n joints.
        t, phase, period: (N,) s (period NaN where a posture was held).
        motion: (N,) motion name per sample (object array of str).
        q, dq, ddq: (N, n) reference (rad, rad/s, rad/s^2). ee: (N, 3) reference end effector (m).
        mq, mdq: (N, n) measured joints (rad, rad/s); NaN where not recorded.
        settled: (N,) 1 where the output was on its motion's cycle, 0 while joining it.
        program: (N,) the program played (its row in the history; 0 none).
        set: (N,) the set of that program played, from 1 (0: none or a rest).
        reps: (N,) the set's repetitions so far, as the runtime counts them (once settled).
    """

    joint_names: tuple[str, ...]
    t: np.ndarray
    phase: np.ndarray
    motion: np.ndarray
    period: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ee: np.ndarray
    mq: np.ndarray
    mdq: np.ndarray
    settled: np.ndarray
    program: np.ndarray
    set: np.ndarray
    reps: np.ndarray

    @property
    def moving(self) -> np.ndarray:
        """(N,) bool: samples of a motion played, not a hold (still or stopped) or a rest."""
        return (self.motion != HOLD_MOTION) & (self.motion != REST_MOTION)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def rate(self) -> float:
        """Sampling rate (Hz): 1 / the median sample spacing."""
        if len(self) < 2:
            raise ValueError("a recording of fewer than 2 samples has no rate")
        return float(1.0 / np.median(np.diff(self.t)))

    def window(self, t_start: float, t_end: float) -> "Recording":
        """The samples with t_start <= t <= t_end (s)."""
        keep = (self.t >= t_start) & (self.t <= t_end)
        return Recording(self.joint_names, *(getattr(self, f.name)[keep] for f in fields(self)[1:]))


def _filled(line: str) -> str:
    """A CSV line with each empty cell written "nan" (the number parser's missing value); after
    the first pass no two empty cells touch, so two passes fill every run of them."""
    line = line.replace(",,", ",nan,").replace(",,", ",nan,")
    return ("nan" if line.startswith(",") else "") + line + ("nan" if line.endswith(",") else "")


def _numbers(lines: list[str], use: list[int]) -> np.ndarray:
    """(N, k) float64 of the columns `use` of the filled lines (numpy's C parser, exact doubles)."""
    if not lines:
        return np.empty((0, len(use)))
    return np.loadtxt(lines, delimiter=",", usecols=use, comments=None, ndmin=2, dtype=np.float64)


def _first_bad_cell(lines: list[str], use: list[int], names: list[str]) -> ValueError:
    """The error naming the first cell, row by row and in header order, that is not a number
    (parsed again one row, then one cell, at a time: only once the rows were refused)."""
    for i, line in enumerate(lines):
        try:
            _numbers([line], use)
            continue
        except ValueError:
            pass
        for k, name in zip(use, names):
            try:
                _numbers([line], [k])
            except ValueError:
                cell = line.split(",")[k]
                return ValueError(f"recording CSV line {i + 2}, column {name!r}: {cell!r} is not a number")
    raise AssertionError("the rows were refused but none of them is")


def parse_recording(text: str) -> Recording:
    """Parse the recording CSV text (header row, then one row per sample; blank lines skipped).

    Raises ValueError naming the line (counted over the header and the non-blank rows): no
    header, a column missing, a row of the wrong length, a cell that is not a number.
    """
    lines = text.splitlines()
    if not lines:
        raise ValueError("the recording CSV is empty (no header row)")
    header = lines[0].split(",") if lines[0] else []
    joints = tuple(name[len(_JOINT_PREFIX):] for name in header if name.startswith(_JOINT_PREFIX))
    for need in schema.header([f for f in schema.RECORDING if f.shape != "joints"
                               and f.name not in schema.OPTIONAL_DEFAULTS], joints):
        if need not in header:
            raise ValueError(f"the recording CSV has no column {need!r}; its columns are {header}")
    if not joints:
        raise ValueError("the recording CSV has no joint columns q_<joint>")
    rows = [line for line in lines[1:] if line]
    widths = np.fromiter((line.count(",") + 1 for line in rows), dtype=np.int64, count=len(rows))
    wrong = np.flatnonzero(widths != len(header))
    good = int(wrong[0]) if wrong.size else len(rows)   # the rows before the first of a wrong length
    col = {name: k for k, name in enumerate(header)}
    numeric = [h for h in header if h != schema.MOTION.name]
    use = [col[h] for h in numeric]
    filled = [_filled(line) for line in rows[:good]]
    try:         # a bad cell in the rows before the first of a wrong length is the first error
        values = _numbers(filled, use)
    except ValueError:
        raise _first_bad_cell(filled, use, numeric) from None
    motion_col = col[schema.MOTION.name]
    motion = np.empty(good, dtype=object)
    motion[:] = [line.split(",", motion_col + 1)[motion_col] for line in rows[:good]]
    if wrong.size:
        raise ValueError(f"recording CSV line {good + 2}: {int(widths[good])} values for {len(header)} columns")
    where = {h: k for k, h in enumerate(numeric)}

    def field(f: schema.Field) -> np.ndarray:
        if f.shape == "text":        # the motion, the recording's one text field
            return motion
        if f.shape == "scalar":
            if f.name not in where:                              # an older file's
                return np.full(len(rows), schema.OPTIONAL_DEFAULTS[f.name])
            return values[:, where[f.name]]
        names = f.columns(joints)
        if all(c in where for c in names):
            return values[:, [where[c] for c in names]]
        return np.full((len(rows), len(joints)), np.nan)       # not recorded (e.g. no measured arm)

    return Recording(joint_names=joints, **{f.name: field(f) for f in schema.RECORDING})


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """`parse_recording` of a CSV file."""
    with open(path, newline="") as fh:
        return parse_recording(fh.read())
