"""Reading the runtime's shared memory in the API process: frames, loop timing, the recording.

`FrameReader.latest()` decodes the newest frame at most once per loop sequence number, however
many threads and stream clients ask (a cheap integer read decides whether the cached copy is
still the newest), so a hundred stream clients cost one decode per tick, not a hundred.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from cpg import schema
from server.frame import STALE_AFTER_S, Frame
from server.loop import LoopCounters, LoopTiming, timing_statistics
from server.station import STATES, State
from server.runtime.recording_format import BLOCK_ROWS, RowFormat
from server.runtime.shared import (FLAG_FAULT, FLAG_HELD, FLAG_LIMITS_PENDING,
                                   FLAG_RECOVERED, FLAG_SETTLED, HOLD_ID, REST_ID,
                                   PROGRAM_STATES, PSI_MODES, Header, SharedState)

#: Frame.motion while a posture is held.
HOLD_MOTION = "hold"
#: a recording row's motion during a program's rest
REST_MOTION = "rest"


@dataclass(frozen=True)
class Snapshot:
    """The newest frame and the runtime's state published with it.

    gamma: phase gain. flags: FLAG_* bits. program_state: one of PROGRAM_STATES;
    program_index: next entry; program_elapsed: program time, s. resume_motion / resume_period:
    what Resume plays (None: nothing). psi_mode: "exact" | "saturated" | "unknown".
    applied: id of the newest command applied. heartbeat_ns: monotonic time it was written.
    limits_id: the bounds in force (0: the robot's); `limits_pending`: moving inside new ones.
    station: the station's state (`server.station.State`). program_mark: program time the
    current entry was applied at, s; program_cycles: cycles it has played since.
    """

    frame: Frame
    gamma: float
    flags: int
    program_state: str
    program_index: int
    program_elapsed: float
    resume_motion: str | None
    resume_period: float | None
    psi_mode: str
    applied: int
    heartbeat_ns: int
    limits_id: int = 0
    station: State = State.STILL
    program_mark: float = 0.0
    program_cycles: float = 0.0
    program_id: int = 0

    @property
    def settled(self) -> bool:
        """The output has joined its motion's cycle since the last switch."""
        return bool(self.flags & FLAG_SETTLED)

    @property
    def limits_pending(self) -> bool:
        return bool(self.flags & FLAG_LIMITS_PENDING)

    @property
    def held(self) -> bool:
        return bool(self.flags & FLAG_HELD)

    @property
    def recovered(self) -> bool:
        return bool(self.flags & FLAG_RECOVERED)



class FrameReader:
    """Decodes frames of `shared` with the library's `motion_names` (id order)."""

    def __init__(self, shared: SharedState, motion_names: list[str]) -> None:
        self.shared = shared
        self.motion_names = motion_names        # shared with the controller: motions get added
        self._row = np.empty(shared.layout.width)
        self._lock = threading.Lock()
        self._cached: Snapshot | None = None

    def _name(self, code: float) -> str | None:
        if not math.isfinite(code):
            return None
        index = int(code)
        return HOLD_MOTION if index == HOLD_ID else self.motion_names[index]

    def head(self) -> int:
        return self.shared.head()

    def latest(self) -> Snapshot | None:
        """The newest frame (None before the first); never blocks the writer."""
        cached = self._cached
        head = self.shared.head()
        if cached is not None and cached.frame.seq == head:
            return cached
        with self._lock:
            cached = self._cached
            if cached is not None and cached.frame.seq == self.shared.head():
                return cached
            row, L = self._row, self.shared.layout
            seq = self.shared.read_latest(row)
            if seq < 0:
                return None
            flags = int(row[L.FLAGS])
            status = "fault" if flags & FLAG_FAULT else "held" if flags & FLAG_HELD else "ok"
            period = float(row[L.PERIOD])
            frame = Frame(seq=seq, t=float(row[L.T]), phase=float(row[L.PHASE]),
                          motion=self._name(row[L.MOTION]) or HOLD_MOTION,
                          period=None if math.isnan(period) else period,
                          q=row[L.q].copy(), dq=row[L.dq].copy(), ddq=row[L.ddq].copy(),
                          ee=row[L.ee].copy(), mq=row[L.mq].copy(), mdq=row[L.mdq].copy(),
                          status=status, lyapunov=float(row[L.LYAPUNOV]),
                          station=STATES[int(row[L.STATION])].value)
            resume_period = float(row[L.RESUME_PERIOD])
            snapshot = Snapshot(
                frame=frame, gamma=float(row[L.GAMMA]), flags=flags,
                program_state=PROGRAM_STATES[int(row[L.PROGRAM_STATE])],
                program_index=int(row[L.PROGRAM_INDEX]),
                program_elapsed=float(row[L.PROGRAM_ELAPSED]),
                resume_motion=self._name(row[L.RESUME_MOTION]),
                resume_period=None if math.isnan(resume_period) else resume_period,
                psi_mode=PSI_MODES[int(row[L.PSI_MODE])], applied=int(row[L.APPLIED]),
                heartbeat_ns=int(self.shared.header[Header.HEARTBEAT_NS]),
                limits_id=int(row[L.LIMITS]), station=STATES[int(row[L.STATION])],
                program_mark=float(row[L.PROGRAM_MARK]),
                program_cycles=float(row[L.PROGRAM_CYCLES]),
                program_id=int(row[L.PROGRAM_ID]))
            self._cached = snapshot
            return snapshot

    def age_s(self) -> float:
        """Wall time since the newest frame was written, s."""
        return (time.monotonic_ns() - int(self.shared.header[Header.HEARTBEAT_NS])) * 1e-9

    def stale(self) -> bool:
        return self.age_s() > STALE_AFTER_S

    def counters(self) -> LoopCounters:
        h = self.shared.header
        return LoopCounters(ticks=int(h[Header.TICKS]), steps=int(h[Header.STEPS]),
                            overruns=int(h[Header.OVERRUNS]), errors=int(h[Header.ERRORS]))

    def faults(self) -> int:
        return int(self.shared.header[Header.FAULTS])

    def timing_index(self) -> int:
        """Periods recorded so far (a mark for `timing(since=...)`)."""
        return int(self.shared.header[Header.TIMING_INDEX])

    def timing(self, rate_hz: float, since: int | None = None) -> LoopTiming:
        """Loop timing over its window, or over the periods recorded after mark `since` while
        fewer than a window of them exist (start-up is not the service's steady state)."""
        periods, work = self.shared.copy_timing()
        if since is not None:
            index = self.timing_index()
            count = index - since
            if 0 <= count < periods.size:
                keep = np.arange(index - count, index) % periods.size
                periods, work = periods[keep], work[keep]
        return timing_statistics(periods, work, self.counters(), rate_hz)


def with_status(frame: Frame, status: str) -> Frame:
    """`frame` reported with another status (stale, dead: then the station is `fault`)."""
    if frame.status == status:
        return frame
    return replace(frame, status=status, station="fault" if status == "dead" else frame.station)


class SharedRecording:
    """The runtime's recording ring as CSV (t, phase, motion, period, q, dq, ddq, ee, mq, mdq and
    what `cpg.schema.RECORDING` adds), numbers written as `server.runtime.recording_format` says."""

    def __init__(self, shared: SharedState, joint_names: list[str], motion_names: list[str],
                 rate: float) -> None:
        self.shared = shared
        self.joint_names = list(joint_names)
        self.motion_names = motion_names        # shared with the controller: motions get added
        self.rate = float(rate)
        self._format = RowFormat(schema.RECORDING, len(self.joint_names))

    def header(self) -> list[str]:
        """The CSV header: the recording of `cpg.schema`, a column per joint named q_<joint>."""
        return schema.header(schema.RECORDING, self.joint_names)

    def header_line(self) -> str:
        """The CSV header row, ended by a newline."""
        return ",".join(self.header()) + "\n"

    def snapshot(self, seconds: float | None = None) -> np.ndarray:
        """Rows oldest first (optionally only the last `seconds` of CPG time)."""
        data = self.shared.copy_recording()
        if seconds is not None and data.shape[0]:
            data = data[data[:, 0] >= data[-1, 0] - seconds]
        return data

    def count(self) -> int:
        """Rows written so far (a cursor for `rows_since`)."""
        return int(self.shared.header[Header.REC_COUNT])

    def rows_since(self, count: int) -> tuple[np.ndarray, int, int]:
        """Rows written after cursor `count`: (rows oldest first, the new cursor, rows lost to
        the ring before this read). Poll it at least every `record_seconds` to lose none."""
        return self.shared.recording_since(count)

    def blocks(self, seconds: float | None = None,
               block_rows: int = BLOCK_ROWS) -> Iterator[np.ndarray]:
        """The rows `snapshot(seconds)` holds, as copies of at most `block_rows` rows each
        ((k, W) float64, oldest first), read from the ring one block at a time: constant memory
        however long the ring. The rows written after the call are not included; rows the
        writer overwrites before their block is read are skipped (none while a block is read
        faster than the ring's length)."""
        ring = self.shared.geometry.recording_rows
        data = self.shared.recording
        end = self.count()
        cursor = max(0, end - ring + 1)          # one row of margin for the row being written
        since = -math.inf                        # the oldest t kept (s of CPG time)
        if seconds is not None and end > cursor:
            since = float(data[(end - 1) % ring, 0]) - seconds
        while cursor < end:
            cursor = max(cursor, self.count() - ring + 1)      # lapped by the writer: skip
            if cursor >= end:
                return
            stop = min(cursor + block_rows, end)
            block = data[np.arange(cursor, stop) % ring]       # a copy
            overwritten = self.count() - ring + 1 - cursor      # during the copy
            if overwritten > 0:
                block = block[overwritten:]
            if seconds is not None:
                block = block[block[:, 0] >= since]
            cursor = stop
            if len(block):
                yield block

    def motion_name(self, code: float) -> str:
        """A recording row's motion: a name, "hold" (still or stopped) or "rest" (a program's)."""
        index = int(code)
        if index == HOLD_ID:
            return HOLD_MOTION
        return REST_MOTION if index == REST_ID else self.motion_names[index]

    def format_rows(self, rows: np.ndarray, t0: float = 0.0) -> str:
        """CSV lines (no header) of `rows` ((N, W) as the ring holds them), t written as
        t - `t0` (s); period empty for a posture (`server.runtime.recording_format`)."""
        return self._format.lines(rows, self.motion_name, t0)

    def iter_csv(self, seconds: float | None = None) -> Iterator[str]:
        """CSV text in pieces: the header row, then the rows of `blocks(seconds)` (t in CPG
        time, s), a block at a time."""
        yield self.header_line()
        for block in self.blocks(seconds):
            yield self.format_rows(block)

    def to_csv(self, seconds: float | None = None) -> str:
        """CSV text: header row, then one row per sample (period empty for a posture)."""
        return "".join(self.iter_csv(seconds))
