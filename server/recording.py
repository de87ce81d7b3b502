"""A fixed-size ring buffer of the reference and measured trajectory, dumped as CSV.

The loop thread appends one row every `1 / rate` s of CPG time; readers take a copy under a
short lock. Memory: rows * (2 + 5 n + 3) float64 (300 s at 100 Hz, 7 joints: about 9 MB).
"""

from __future__ import annotations

import io
import math
import threading

import numpy as np

from server.frame import Frame


class Recording:
    """Ring buffer of `seconds * rate` rows for a robot with joints `joint_names`."""

    def __init__(self, joint_names: list[str], *, seconds: float, rate: float) -> None:
        self.joint_names = list(joint_names)
        self.rate = float(rate)
        self.rows = max(1, int(math.ceil(seconds * rate)))
        n = len(self.joint_names)
        # columns: t, phase, period, q(n), dq(n), ddq(n), ee(3), mq(n), mdq(n)
        self.width = 3 + 5 * n + 3
        self._data = np.zeros((self.rows, self.width))
        self._motion = np.zeros(self.rows, dtype=np.int32)   # index into self._motion_names
        self._motion_names: list[str] = []
        self._motion_index: dict[str, int] = {}
        self._count = 0
        self._next_t = -math.inf
        self._lock = threading.Lock()

    def maybe_append(self, frame: Frame) -> None:
        """Append `frame` when at least 1/rate s of CPG time passed since the last row."""
        if frame.t + 1e-9 < self._next_t:
            return
        self._next_t = frame.t + 1.0 / self.rate
        code = self._motion_index.get(frame.motion)
        if code is None:
            code = self._motion_index[frame.motion] = len(self._motion_names)
            self._motion_names.append(frame.motion)
        row = np.concatenate(([frame.t, frame.phase,
                               math.nan if frame.period is None else frame.period],
                              frame.q, frame.dq, frame.ddq, frame.ee, frame.mq, frame.mdq))
        with self._lock:
            i = self._count % self.rows
            self._data[i] = row
            self._motion[i] = code
            self._count += 1

    def header(self) -> list[str]:
        names = self.joint_names
        cols = ["t", "phase", "motion", "period"]
        for prefix in ("q", "dq", "ddq"):
            cols += [f"{prefix}_{j}" for j in names]
        cols += ["ee_x", "ee_y", "ee_z"]
        for prefix in ("mq", "mdq"):
            cols += [f"{prefix}_{j}" for j in names]
        return cols

    def snapshot(self, seconds: float | None = None) -> tuple[np.ndarray, list[str]]:
        """Rows oldest first (optionally only the last `seconds`) and their motion names."""
        with self._lock:
            count = self._count
            if count <= self.rows:
                data = self._data[:count].copy()
                codes = self._motion[:count].copy()
            else:
                start = count % self.rows
                data = np.roll(self._data, -start, axis=0)
                codes = np.roll(self._motion, -start)
            names = list(self._motion_names)
        if seconds is not None and data.shape[0]:
            keep = data[:, 0] >= data[-1, 0] - seconds
            data, codes = data[keep], codes[keep]
        return data, [names[c] for c in codes]

    def to_csv(self, seconds: float | None = None) -> str:
        """CSV text: header row, then one row per sample (period empty for a posture)."""
        data, motions = self.snapshot(seconds)
        out = io.StringIO()
        out.write(",".join(self.header()) + "\n")
        for row, motion in zip(data, motions):
            period = "" if math.isnan(row[2]) else repr(float(row[2]))
            rest = ",".join(repr(float(v)) for v in row[3:])
            out.write(f"{float(row[0])!r},{float(row[1])!r},{motion},{period},{rest}\n")
        return out.getvalue()
