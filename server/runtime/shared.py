"""The shared-memory block between the runtime process (one writer) and the API process (readers).

One `multiprocessing.shared_memory` segment holds, at fixed offsets:

- a header of int64 counters (`Header`: the newest frame's sequence number, the writer's pid, the
  loop's tick/overrun counters, the recording's row count, ...);
- a ring of `slots` frames. A frame is a flat float64 record with named fields (`FrameLayout`):
  seq, t, phase, motion id, period, gamma, Lyapunov value, status flags, the program's progress,
  then q, dq, ddq (n each), ee (3), mq, mdq (n each). Each slot has a version counter (a seqlock):
  the writer makes it odd, writes the slot, makes it even again, then publishes the slot as the
  newest. A reader copies the slot and keeps the copy only when the version was even and
  unchanged across the copy, so it never sees a torn frame and never blocks the writer;
- the loop's timing window: wake-to-wake periods and tick work times, s (ring buffers);
- the recording: `rows` rows of (t, phase, motion id, period, q, dq, ddq, ee, mq, mdq) at the
  recording rate, a ring too.

Nothing on the writer's path allocates or pickles: every write is a slice assignment into
preallocated numpy views. The segment is created by the API process (so it outlives a crashed
runtime, and the last posture is still there to hold) and unlinked by it at shutdown.

Memory ordering: the writer's stores happen in program order on x86-64 (TSO), which the seqlock
relies on; each store is a separate numpy call, so no compiler reorders them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

#: A segment starts with this value, so attaching to a foreign segment fails clearly.
MAGIC = 0x1C96_5A4D_0001
NAN = math.nan

# -- status flags of a frame (bit field, stored as a float64 integer) ----------------------------
FLAG_HELD = 1            # holding a posture (hold, or a fresh runtime after a crash)
FLAG_FAULT = 2           # the last tick had a fault (non-OK step, simulator failure): output held
FLAG_PROGRAM = 4         # a program is running (not paused)
FLAG_RECOVERED = 8       # this runtime was started after the previous one died
FLAG_CONVERGED = 16      # Lyapunov value below the converged threshold
FLAG_LIMITS_PENDING = 32 # moving inside new bounds before they take effect
FLAG_SETTLED = 64        # the output has joined its motion's cycle since the last switch

#: Frame.motion id of the hold posture (library motions are 0..m-1).
HOLD_ID = -1
#: the recording's motion id of a program's rest (the frame says HOLD_ID): a report then tells a
#: rest between two sets from a stop inside one
REST_ID = -2

PROGRAM_STATES = ("none", "running", "paused", "finished", "cancelled")
PSI_MODES = ("exact", "saturated", "unknown")


class Header:
    """Indices of the int64 header fields."""

    MAGIC = 0
    N = 1                 # joints
    SLOTS = 2
    HEAD = 3              # seq of the newest complete frame (-1: none yet); its slot: seq % SLOTS
    WRITER_PID = 5
    GENERATION = 6        # runtime incarnation (0 first, +1 per restart)
    TICKS = 7
    STEPS = 8
    OVERRUNS = 9
    ERRORS = 10
    TIMING_INDEX = 11     # periods written so far (ring index = value % window)
    TIMING_WINDOW = 12
    REC_COUNT = 13        # recording rows written so far
    REC_ROWS = 14
    HEARTBEAT_NS = 15     # time.monotonic_ns() of the newest frame
    FAULTS = 16
    # the stop channel: the API process writes STOP_REQUEST (a counter, +1 per stop); the loop
    # reads it at every tick, before any queued command, holds the posture, publishes the frame,
    # then writes STOP_SEQ (that frame's seq) and STOP_APPLIED (the request it applied). A stop
    # so needs no pipe, no queue and no thread of the runtime but the loop's own.
    STOP_REQUEST = 17
    STOP_APPLIED = 18
    STOP_SEQ = 19
    SIZE = 24             # room for a few more


class FrameLayout:
    """Named offsets of a frame record for `n` joints (all float64).

    Scalars: SEQ, T (s), PHASE (s), MOTION (id: library index or HOLD_ID), PERIOD (s, NaN for a
    posture), GAMMA, LYAPUNOV, FLAGS (FLAG_* bits), PROGRAM_STATE (index into PROGRAM_STATES),
    PROGRAM_INDEX (next entry), PROGRAM_ELAPSED (s of program time), RESUME_MOTION (id, or NaN),
    RESUME_PERIOD (s or NaN), PSI_MODE (index into PSI_MODES), APPLIED (id of the newest command
    applied, -1 none), LIMITS (id of the bounds in force: 0 the robot's), STATION (index into
    `server.station.STATES`), PROGRAM_MARK (program time the current entry was applied at, s),
    PROGRAM_CYCLES (cycles the current entry has played, counted once settled), PROGRAM_ID (the
    program's history row, 0 none). Vectors: slices q, dq, ddq, ee, mq, mdq.
    """

    SCALARS = ("SEQ", "T", "PHASE", "MOTION", "PERIOD", "GAMMA", "LYAPUNOV", "FLAGS",
               "PROGRAM_STATE", "PROGRAM_INDEX", "PROGRAM_ELAPSED", "RESUME_MOTION",
               "RESUME_PERIOD", "PSI_MODE", "APPLIED", "LIMITS", "STATION", "PROGRAM_MARK",
               "PROGRAM_CYCLES", "PROGRAM_ID")

    def __init__(self, n: int) -> None:
        self.n = int(n)
        for i, name in enumerate(self.SCALARS):
            setattr(self, name, i)
        start = len(self.SCALARS)
        self.q = slice(start, start + n)
        self.dq = slice(self.q.stop, self.q.stop + n)
        self.ddq = slice(self.dq.stop, self.dq.stop + n)
        self.ee = slice(self.ddq.stop, self.ddq.stop + 3)
        self.mq = slice(self.ee.stop, self.ee.stop + n)
        self.mdq = slice(self.mq.stop, self.mq.stop + n)
        self.width = self.mdq.stop


class RecordingLayout:
    """Columns of a recording row for `n` joints: t, phase, motion id, period, q, dq, ddq, ee,
    mq, mdq, settled (0/1), program (id, 0 none), set (from 1, 0 none), reps (the CSV's order:
    `cpg.schema.RECORDING`)."""

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self.T, self.PHASE, self.MOTION, self.PERIOD = 0, 1, 2, 3
        self.q = slice(4, 4 + n)
        self.dq = slice(self.q.stop, self.q.stop + n)
        self.ddq = slice(self.dq.stop, self.dq.stop + n)
        self.ee = slice(self.ddq.stop, self.ddq.stop + 3)
        self.mq = slice(self.ee.stop, self.ee.stop + n)
        self.mdq = slice(self.mq.stop, self.mq.stop + n)
        self.SETTLED, self.PROGRAM, self.SET, self.REPS = range(self.mdq.stop, self.mdq.stop + 4)
        self.width = self.REPS + 1


@dataclass(frozen=True)
class Geometry:
    """Sizes of a segment: joints, frame slots, timing window (periods), recording rows."""

    n: int
    slots: int = 64
    timing_window: int = 10000
    recording_rows: int = 30000

    def sizes(self) -> tuple[int, int, int, int, int]:
        frame = FrameLayout(self.n).width
        rec = RecordingLayout(self.n).width
        return (Header.SIZE, self.slots, self.slots * frame, 2 * self.timing_window,
                self.recording_rows * rec)

    @property
    def nbytes(self) -> int:
        header, versions, frames, timing, rec = self.sizes()
        return 8 * (header + versions + frames + timing + rec)


class SharedState:
    """Views on one shared-memory segment laid out by `Geometry` (see the module docstring).

    Build with `SharedState.create(geometry)` (the owner: API process) or
    `SharedState.attach(name)` (the runtime, or a second reader). Attributes: `header` (int64
    array), `versions` (int64, per slot), `frames` (float64, slots x width), `periods`, `work`
    (float64 rings, s), `recording` (float64, rows x width), `layout`, `rec_layout`.
    """

    def __init__(self, shm: shared_memory.SharedMemory, geometry: Geometry, owner: bool) -> None:
        self.shm = shm
        self.name = shm.name
        self.geometry = geometry
        self.owner = owner
        self.layout = FrameLayout(geometry.n)
        self.rec_layout = RecordingLayout(geometry.n)
        header, versions, frames, timing, rec = geometry.sizes()
        buf = shm.buf
        offset = 0

        def take(count: int, dtype: type) -> np.ndarray:
            nonlocal offset
            view = np.ndarray((count,), dtype=dtype, buffer=buf, offset=offset)
            offset += 8 * count
            return view

        self.header = take(header, np.int64)
        self.versions = take(versions, np.int64)
        self.frames = take(frames, np.float64).reshape(geometry.slots, self.layout.width)
        timing_view = take(timing, np.float64)
        self.periods = timing_view[:geometry.timing_window]
        self.work = timing_view[geometry.timing_window:]
        self.recording = take(rec, np.float64).reshape(geometry.recording_rows,
                                                       self.rec_layout.width)

    # -- lifecycle -------------------------------------------------------------------------
    @classmethod
    def create(cls, geometry: Geometry) -> "SharedState":
        shm = shared_memory.SharedMemory(create=True, size=geometry.nbytes)
        state = cls(shm, geometry, owner=True)
        state.header[:] = 0
        state.versions[:] = 0
        state.frames[:] = NAN
        state.periods[:] = NAN
        state.work[:] = NAN
        h = state.header
        h[Header.N], h[Header.SLOTS] = geometry.n, geometry.slots
        h[Header.TIMING_WINDOW], h[Header.REC_ROWS] = geometry.timing_window, geometry.recording_rows
        h[Header.HEAD] = -1
        h[Header.MAGIC] = MAGIC            # last: the segment is complete
        return state

    @classmethod
    def attach(cls, name: str) -> "SharedState":
        """Attach to an existing segment by name (raises ValueError for a foreign one)."""
        shm = shared_memory.SharedMemory(name=name)
        head = np.ndarray((Header.SIZE,), dtype=np.int64, buffer=shm.buf)
        if int(head[Header.MAGIC]) != MAGIC:
            shm.close()
            raise ValueError(f"shared memory {name!r} is not an icpg runtime segment")
        geometry = Geometry(n=int(head[Header.N]), slots=int(head[Header.SLOTS]),
                            timing_window=int(head[Header.TIMING_WINDOW]),
                            recording_rows=int(head[Header.REC_ROWS]))
        del head
        return cls(shm, geometry, owner=False)

    def close(self) -> None:
        """Drop the views and close the mapping; the owner also unlinks the segment."""
        for attr in ("header", "versions", "frames", "periods", "work", "recording"):
            setattr(self, attr, None)
        try:
            self.shm.close()
        except BufferError:       # a reader still holds a view: the mapping goes with the process
            pass
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass

    # -- the writer's side -------------------------------------------------------------------
    def begin_frame(self, seq: int) -> np.ndarray:
        """Open slot `seq % slots` for writing (version made odd); returns its row to fill."""
        slot = seq % self.geometry.slots
        self.versions[slot] += 1
        return self.frames[slot]

    def commit_frame(self, seq: int, heartbeat_ns: int) -> None:
        """Close the slot opened by `begin_frame(seq)` and publish it as the newest frame."""
        slot = seq % self.geometry.slots
        self.versions[slot] += 1
        h = self.header
        h[Header.HEAD] = seq
        h[Header.HEARTBEAT_NS] = heartbeat_ns

    # -- the reader's side -------------------------------------------------------------------
    def head(self) -> int:
        """Sequence number of the newest complete frame (-1 before the first)."""
        return int(self.header[Header.HEAD])

    def read_latest(self, out: np.ndarray, retries: int = 1000) -> int:
        """Copy the newest complete frame into `out` (shape (width,)); returns its seq, or -1
        when none was written yet. Retries while the writer is inside the slot."""
        versions, frames, header = self.versions, self.frames, self.header
        for _ in range(retries):
            seq = int(header[Header.HEAD])
            if seq < 0:
                return -1
            slot = seq % self.geometry.slots
            before = int(versions[slot])
            if before & 1:
                continue
            out[:] = frames[slot]
            if int(versions[slot]) == before and int(out[self.layout.SEQ]) == seq:
                return seq
        raise TimeoutError("could not read a consistent frame (the writer kept the slot busy)")

    def copy_recording(self) -> np.ndarray:
        """The recording's valid rows, oldest first, as a copy (rows x width)."""
        header = self.header
        rows = self.geometry.recording_rows
        before = int(header[Header.REC_COUNT])
        data = self.recording.copy()
        after = int(header[Header.REC_COUNT])
        # rows written during the copy overwrote the oldest ones: keep only rows that were
        # complete before the copy and not overwritten since (one row of margin for the row
        # being written)
        newest = before
        oldest = max(0, after - rows + 1)
        if newest <= oldest:
            return data[:0]
        index = np.arange(oldest, newest) % rows
        return data[index]

    def recording_since(self, count: int) -> tuple[np.ndarray, int, int]:
        """Rows written since the recording held `count` rows: (rows oldest first, the count
        they bring it to, rows lost because the ring overwrote them before this read)."""
        header = self.header
        rows = self.geometry.recording_rows
        now = int(header[Header.REC_COUNT])
        oldest = max(count, now - rows + 1)       # one row of margin for the row being written
        lost = max(0, oldest - count)
        if now <= oldest:
            return self.recording[:0].copy(), max(now, count), lost
        data = self.recording[np.arange(oldest, now) % rows].copy()
        if int(header[Header.REC_COUNT]) - rows + 1 > oldest:   # lapped during the copy
            skip = int(header[Header.REC_COUNT]) - rows + 1 - oldest
            data, lost = data[skip:], lost + skip
        return data, now, lost

    def copy_timing(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the loop's period and work-time windows (s; NaN where not yet written)."""
        return self.periods.copy(), self.work.copy()
