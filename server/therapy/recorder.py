"""The session recorder: a thread that drains the runtime's recording ring into a session's CSV.

A session records from its start to its end: `SessionRecorder` reads the rows the runtime wrote
since its cursor (`SharedRecording.rows_since`) every `poll_s` s and appends them to
`therapy/session-<id>/recording.csv` (the header row first), so the file holds every sample at
ICPG_RECORD_RATE Hz, however long the session and however short the ring. The numbers are
written compactly (`server.runtime.recording_format`: about 2.8 MB per minute at 100 Hz).

The file's time base: its `t` column is seconds since the session's start (0 at its first
sample), not the runtime's CPG clock. The CPG time of a row is `t + cpg_offset_s`, written to
`recording.json` beside the file (`TimeBase`): one part per stretch of one offset, from the row
it starts at. A session continued after a crash (`append=True`) keeps its offset while the new
runtime's clock goes on from the old one's, so `t` runs on as the CPG time does; were that clock
to start again lower, a new part begins one sample period after the file's last `t`, so `t`
always increases. A file of an older version (t in CPG time, no `recording.json`) is continued
in CPG time (offset 0).
"""

from __future__ import annotations

import json
import logging
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from server.therapy.downloads import complete_size

if TYPE_CHECKING:
    from server.runtime.reader import SharedRecording

log = logging.getLogger(__name__)

#: seconds between two drains of the recording ring (capped at a quarter of the ring's length)
POLL_S = 0.5
#: the time base's file, beside the recording
TIME_BASE_FILE = "recording.json"


@dataclass(frozen=True)
class TimePart:
    """From data row `first_row` (0 = the first after the header) on, CPG time = t +
    `cpg_offset_s` (s)."""

    first_row: int
    cpg_offset_s: float


@dataclass(frozen=True)
class TimeBase:
    """The parts of a recording's time base, by first row (see the module doc)."""

    parts: tuple[TimePart, ...] = ()

    @staticmethod
    def path_for(recording: Path) -> Path:
        """The time base file of the recording file `recording`."""
        return recording.with_name(TIME_BASE_FILE)

    @classmethod
    def read(cls, recording: Path) -> TimeBase | None:
        """The time base of the recording file `recording`, or None when it has none (a file
        of an older version: t in CPG time)."""
        try:
            data = json.loads(cls.path_for(recording).read_text(encoding="utf-8"))
            return cls(tuple(TimePart(int(p["first_row"]), float(p["cpg_offset_s"]))
                             for p in data["parts"]))
        except FileNotFoundError:
            return None
        except (ValueError, KeyError, TypeError) as exc:    # never written half: edited by hand?
            log.warning("recording time base %s unreadable (%s): taken as none",
                        cls.path_for(recording), exc)
            return None

    def cpg_times(self, t: np.ndarray) -> np.ndarray:
        """The CPG times (N,) s of a recording's rows whose file times are `t` (N,) s (all the
        rows, in file order)."""
        t = np.asarray(t, dtype=np.float64)
        out = t.copy()
        for part in self.parts:              # each part from its first row on, the last wins
            out[part.first_row:] = t[part.first_row:] + part.cpg_offset_s
        return out

    def with_part(self, first_row: int, cpg_offset_s: float) -> TimeBase:
        """This time base with one more part."""
        return TimeBase((*self.parts, TimePart(int(first_row), float(cpg_offset_s))))

    def write(self, recording: Path) -> None:
        """Write it beside `recording` (replacing the file whole: never half written)."""
        path = self.path_for(recording)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps({
            "t": "s since the session's start; CPG time = t + cpg_offset_s of the row's part",
            "parts": [{"first_row": p.first_row, "cpg_offset_s": p.cpg_offset_s}
                      for p in self.parts]}, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)


class SessionRecorder:
    """Drains `recording` (a `server.runtime.reader.SharedRecording`) from `cursor` into the
    CSV file `path` (header row first), every `poll_s` s, in its own thread, until `stop()`.

    rows: samples written; lost: samples the ring overwrote before they were read (0 when the
    thread keeps up, which it does when poll_s is below the ring's length). `t` in the file is
    seconds since the session's start (the module doc; `recording.json` holds the CPG offset).
    `append`: continue the file (a session after a crash): a torn last line is cut off first."""

    def __init__(self, recording: SharedRecording, path: Path, cursor: int, poll_s: float, *,
                 append: bool = False) -> None:
        self.recording = recording
        self.path = path
        self.cursor = int(cursor)
        self.poll_s = float(poll_s)
        self.rows = 0
        self.lost = 0
        self._stop = threading.Event()
        self._drain_lock = threading.Lock()
        #: the time base so far, the offset in force (None: until the first row) and the
        #: file's last t (s; None: no row yet)
        self.time_base = TimeBase()
        self._offset: float | None = None
        self._last_t: float | None = None
        path.parent.mkdir(parents=True, exist_ok=True)
        if append and path.exists():
            # a session continued after a crash: its rows so far count, new ones follow
            self._last_t = cut_torn_line(path)
            self.rows = count_rows(path)
            base = TimeBase.read(path)
            if base is None and self.rows:                # an older file: t in CPG time
                base = TimeBase((TimePart(0, 0.0),))
                base.write(path)
            self.time_base = base or TimeBase()
            if self.time_base.parts:
                self._offset = self.time_base.parts[-1].cpg_offset_s
            self._file = open(path, "a", encoding="utf-8", newline="")
            if not path.stat().st_size:                   # even the header was torn
                self._file.write(recording.header_line())
        else:
            self._file = open(path, "w", encoding="utf-8", newline="")
            self._file.write(recording.header_line())
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name=f"icpg-recorder-{path.parent.name}",
                                        daemon=True)
        self._thread.start()

    def _time_base_for(self, first_t: float) -> float:
        """The CPG offset of the rows from one whose CPG time is `first_t` (s): the one in force,
        or a new part's (the session's first row at t = 0, or a clock that went back)."""
        if self._offset is not None and (self._last_t is None or first_t - self._offset > self._last_t):
            return self._offset
        start = 0.0 if self._last_t is None else self._last_t + 1.0 / self.recording.rate
        self._offset = first_t - start
        self.time_base = self.time_base.with_part(self.rows, self._offset)
        self.time_base.write(self.path)                 # before the rows it describes
        return self._offset

    def drain(self) -> None:
        """Write every row recorded so far (from this thread or another: the recovery point's
        writer calls it before it saves a point)."""
        with self._drain_lock:
            if self._file.closed:
                return
            rows, self.cursor, lost = self.recording.rows_since(self.cursor)
            self.lost += int(lost)
            if len(rows):
                offset = self._time_base_for(float(rows[0, 0]))
                self._file.write(self.recording.format_rows(rows, offset))
                self._file.flush()
                self.rows += len(rows)
                self._last_t = float(rows[-1, 0]) - offset

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.drain()
            except Exception:  # noqa: BLE001 - keep recording; the log says what failed
                log.exception("session recorder: a drain failed")

    def stop(self) -> None:
        """Stop the thread, write what is left, close the file. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(5.0)
        try:
            self.drain()
        finally:
            with self._drain_lock:
                self._file.close()


def count_rows(path: Path) -> int:
    """Data rows of a recording file (lines after the header; a torn last line is not one)."""
    rows = 0
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            rows += chunk.count(b"\n")
    return max(0, rows - 1)


def cut_torn_line(path: Path) -> float | None:
    """Cut a torn last line (a crash while it was written) off the recording file `path`; the
    t (s, first cell) of its last data row, or None when it has none."""
    size = path.stat().st_size
    whole = complete_size(path, size)
    if whole < size:
        with open(path, "r+b") as handle:
            handle.truncate(whole)
    with open(path, "rb") as handle:
        handle.seek(max(0, whole - (1 << 16)))
        lines = handle.read().splitlines()
    try:
        return float(lines[-1].split(b",", 1)[0])
    except (IndexError, ValueError):             # no line, or the header alone ("t,...")
        return None


__all__ = ["POLL_S", "SessionRecorder", "TIME_BASE_FILE", "TimeBase", "TimePart",
           "count_rows", "cut_torn_line"]
