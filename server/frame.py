"""The loop's output sample, as published to the websocket stream and the console.

Its fields and their order (the stream's JSON keys) are the frame of `cpg.schema`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from cpg.schema import FRAME_ARRAYS, FRAME_KEYS

#: A frame older than this (s of wall time) is reported with status "stale".
STALE_AFTER_S = 0.1

#: a value of the frame's JSON object: a number, a name, None (a posture's period), an array's list
FrameValue = int | float | str | None | list[float]


@dataclass(frozen=True)
class Frame:
    """One loop sample. Arrays have shape (n,) per joint unless stated.

    seq: loop tick counter (increases by the number of loop periods per tick).
    t: CPG time, s.  phase: CPG phase phi, s.  motion: name of the desired motion.
    period: period the motion is played at, s (None for a constant posture).
    q, dq, ddq: reference position (rad), velocity (rad/s), acceleration (rad/s^2).
    ee: end-effector position of the reference posture, shape (3,), m.
    mq, mdq: measured position (rad) and velocity (rad/s) of the (simulated) robot.
    status: "ok" | "held" (holding a posture) | "fault" (the last tick held its output after a
        fault) | "stale" (no new frame for STALE_AFTER_S) | "dead" (the runtime process died;
        this is the last frame it published).
    lyapunov: the oscillator's Lyapunov value (0 on the cycle).
    station: the station's state: still | moving | stopped | settling | fault (the runtime is
        down); see docs/safety.md.
    """

    seq: int
    t: float
    phase: float
    motion: str
    period: float | None
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ee: np.ndarray
    mq: np.ndarray
    mdq: np.ndarray
    status: str = "ok"
    lyapunov: float = 0.0
    station: str = "still"

    def as_dict(self) -> dict[str, FrameValue]:
        """The stream's JSON object: the schema's keys in order, arrays as lists."""
        values = vars(self)      # the fields by name: one dict lookup each, close to a dict literal
        out: dict[str, FrameValue] = {k: values[k] for k in FRAME_KEYS}
        for k in FRAME_ARRAYS:
            out[k] = values[k].tolist()
        return out

    def to_json(self) -> str:
        """The stream's message: compact JSON (no NaN: a non-finite value raises ValueError)."""
        return json.dumps(self.as_dict(), separators=(",", ":"), allow_nan=False)
