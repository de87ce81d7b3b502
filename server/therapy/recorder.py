"""The session recorder: a thread that drains the runtime's recording ring into a session's CSV.

A session records from its start to its end: `SessionRecorder` reads the rows the runtime wrote
since its cursor (`SharedRecording.rows_since`) every `poll_s` s and appends them to
`therapy/session-<id>/recording.csv` (the header row first), so the file holds every sample at
ICPG_RECORD_RATE Hz, however long the session and however short the ring.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from server.runtime.reader import SharedRecording

log = logging.getLogger(__name__)

#: seconds between two drains of the recording ring (capped at a quarter of the ring's length)
POLL_S = 0.5


class SessionRecorder:
    """Drains `recording` (a `server.runtime.reader.SharedRecording`) from `cursor` into the
    CSV file `path` (header row first), every `poll_s` s, in its own thread, until `stop()`.

    rows: samples written; lost: samples the ring overwrote before they were read (0 when the
    thread keeps up, which it does when poll_s is below the ring's length)."""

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
        path.parent.mkdir(parents=True, exist_ok=True)
        if append and path.exists():
            # a session continued after a crash: its rows so far count, new ones follow
            self.rows = count_rows(path)
            self._file = open(path, "a", encoding="utf-8", newline="")
        else:
            self._file = open(path, "w", encoding="utf-8", newline="")
            self._file.write(",".join(recording.header()) + "\n")
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name=f"icpg-recorder-{path.parent.name}",
                                        daemon=True)
        self._thread.start()

    def drain(self) -> None:
        """Write every row recorded so far (from this thread or another: the recovery point's
        writer calls it before it saves a point)."""
        with self._drain_lock:
            if self._file.closed:
                return
            rows, self.cursor, lost = self.recording.rows_since(self.cursor)
            self.lost += int(lost)
            if len(rows):
                self._file.write(self.recording.format_rows(rows))
                self._file.flush()
                self.rows += len(rows)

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


__all__ = ["POLL_S", "SessionRecorder", "count_rows"]
