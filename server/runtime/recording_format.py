"""The recording's CSV rows, written compactly and vectorised (`RowFormat`).

A recording row is the fields of `cpg.schema.RECORDING` in their order: t, phase, motion (the
one text field), period, then whatever follows (joint vectors, the end-effector point, scalars
appended later); a joint vector is one column per joint, a point one per axis.

Each number is written with a fixed precision that is sufficient for what it measures, not with
`repr` (17 significant digits, 2 to 3 times the bytes):

- a scalar field (t, phase and period in s; counters and flags appended after them): ``%.10g``,
  10 significant digits. In a session t and phase stay below 1e5 s (28 h), so they are exact to
  1e-5 s or better, and the live ring's t (the CPG clock) to 1e-4 s for 11 days of uptime (the
  samples are 1/ICPG_RECORD_RATE = 10 ms apart at 100 Hz); whole numbers up to 1e10 are
  written exactly ("8", "12", "1").
- a joint vector or a point (q, mq in rad; dq, mdq in rad/s; ddq in rad/s^2; ee in m):
  ``%.7g``, 7 significant digits: a value below 10 is written to 6 decimals or more, so a joint
  position (the iiwa's stay within 3.06 rad) is off by at most 5e-7 rad and an end-effector
  coordinate (within 1.3 m) by at most 0.5 micrometre; in general the error is at most 5e-7 of
  the value. That is far below what the report measures (millimetres of path error, degrees of
  range, speeds in cm/s) and below the measured arm's own resolution.
- a magnitude below `TINY` (1e-12) is written 0: the oscillator's velocity settles to values
  like -8.4e-323 (denormals) that carry no information and would take 10 bytes each; a
  negative zero is written 0 too.
- a missing value (NaN: a posture's period, a joint not measured) is an empty cell.

A row is then a little over half the bytes of the `repr` one (for the 7-joint iiwa playing a
circle with the simulated arm: 470 instead of 850 bytes, so 2.8 MB per minute at 100 Hz instead
of 5.1 MB; gzip takes it to 37 %: `GET /api/sessions/{id}/recording.csv.gz`). The reader
(`server.therapy.report.recording.parse_recording`) reads both.

The rows of a block are formatted by one ``%`` operation per run of rows of one motion: the row's
number format repeated for every row of the run, applied to the run's values at once (no Python
call per value or per row); NaN cells are emptied by one text replace over the numbers (which
never contain a motion name), and the motion is put in by a second.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from cpg import schema

#: magnitudes below this are written 0
TINY = 1e-12
#: the number format of a scalar field and of a joint vector's or a point's column
SCALAR_FORMAT = "%.10g"
ARRAY_FORMAT = "%.7g"
#: rows formatted at a time by the streamed writers (5 s at 100 Hz: about 0.23 MB of text, 2 MB
#: of Python memory while formatted)
BLOCK_ROWS = 500

#: where the motion goes in a formatted row until it is put in (a character no number holds)
_MARK = "\x00"


def column_formats(fields: Sequence[schema.Field], joints: int) -> list[str]:
    """The `%` format of each CSV column of `fields` for `joints` joints ("" for a text field).

    `joints` only counts the columns of a joint vector (their names do not matter here)."""
    labels = [str(k) for k in range(joints)]
    out: list[str] = []
    for f in fields:
        fmt = "" if f.shape == "text" else ARRAY_FORMAT if f.is_array else SCALAR_FORMAT
        out += [fmt] * len(f.columns(labels))
    return out


def cleaned(values: np.ndarray) -> np.ndarray:
    """`values` (any shape, float) with every magnitude below TINY, and -0.0, made 0.0; NaN and
    the rest as they are (a new array)."""
    return np.where(np.abs(values) < TINY, 0.0, values)


class RowFormat:
    """Formats rows of the recording of `fields` (one text field, the motion) for `joints` joints.

    rows: (N, W) float64, W the columns of `fields` (the text column holds a motion code that
    `motion_name` turns into its name). t0: subtracted from the first column (t, s).
    """

    def __init__(self, fields: Sequence[schema.Field], joints: int) -> None:
        formats = column_formats(fields, joints)
        texts = [k for k, fmt in enumerate(formats) if not fmt]
        if len(texts) != 1:
            raise ValueError(f"a recording row has one text column (the motion), not {len(texts)}")
        self.width = len(formats)
        self.text = texts[0]
        # the mark holds the motion's cell until the numbers are written: "t,phase,MARK,period,..."
        self._line = ",".join(formats[:self.text] + [_MARK] + formats[self.text + 1:]) + "\n"

    def lines(self, rows: np.ndarray, motion_name: Callable[[float], str], t0: float = 0.0) -> str:
        """CSV lines (no header) of `rows` (N, W), each ended by a newline; "" for no rows."""
        if rows.ndim != 2 or rows.shape[1] != self.width:
            raise ValueError(f"rows of {self.width} columns expected, got shape {rows.shape}")
        if not len(rows):
            return ""
        codes = rows[:, self.text]
        values = cleaned(np.delete(rows, self.text, axis=1))
        if t0:
            values[:, 0] = cleaned(values[:, 0] - t0)
        # runs of one motion code: each formatted at once, its motion put in by one replace
        changes = np.flatnonzero(codes[1:] != codes[:-1]) + 1
        starts = np.concatenate(([0], changes))
        ends = np.concatenate((changes, [len(rows)]))
        out = []
        for a, b in zip(starts.tolist(), ends.tolist()):
            text = (self._line * (b - a)) % tuple(values[a:b].ravel().tolist())
            out.append(text.replace("nan", "").replace(_MARK, motion_name(codes[a])))
        return "".join(out)


__all__ = ["ARRAY_FORMAT", "BLOCK_ROWS", "RowFormat", "SCALAR_FORMAT", "TINY", "cleaned",
           "column_formats"]
