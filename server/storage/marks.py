"""Best-effort updates of event rows already written (`History.mark_applied` / `mark_refused`).

A caller's `put` returns at once: one background thread writes what is queued, in batches of
what is waiting, so a locked database never delays an acknowledgement. A batch that fails is
tried MARK_ATTEMPTS times, 1 s apart, then given up with a warning (never raised). `wait` lets
a reader (`History.page`) see the marks queued before it.
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass

from sqlalchemy import Engine, update

from server.storage.database import short_error
from server.storage.models import EventRow, RowValues

log = logging.getLogger(__name__)

#: tries of a batch of best-effort marks (1 s apart) before it is given up with a warning
MARK_ATTEMPTS = 3


@dataclass(frozen=True)
class Mark:
    """A queued best-effort update of one event row (`what`: applied or refused)."""

    row_id: int
    values: RowValues
    what: str


class MarkWriter:
    """The queue of marks and the thread that writes them, until `close()`. `closed` is the
    store's: once it is set no mark is taken and a failed batch is not retried."""

    def __init__(self, engine: Engine, closed: threading.Event) -> None:
        self._engine = engine
        self._closed = closed
        self._marks: queue.SimpleQueue[Mark | None] = queue.SimpleQueue()
        self._cond = threading.Condition()
        self._queued = 0
        self._done = 0
        self._thread = threading.Thread(target=self._run, name="icpg-storage-marks", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def put(self, mark: Mark) -> None:
        """Queue `mark` (returns at once); after close, only warn that the row is not marked."""
        if self._closed.is_set():
            log.warning("history closed: row %d not marked %s", mark.row_id, mark.what)
            return
        with self._cond:
            self._queued += 1
        self._marks.put(mark)

    def wait(self, timeout: float) -> None:
        """Wait (at most `timeout` s) until every mark queued so far is written or given up."""
        with self._cond:
            target = self._queued
            self._cond.wait_for(lambda: self._done >= target, timeout)

    def close(self, timeout: float) -> None:
        """Write the queued marks, then stop the thread (waiting at most `timeout` s)."""
        self._marks.put(None)
        self._thread.join(timeout)

    def _run(self) -> None:
        """Background: apply queued marks, in batches of what is waiting, until close()."""
        stop = False
        while not stop:
            batch = [self._marks.get()]
            while True:
                try:
                    batch.append(self._marks.get_nowait())
                except queue.Empty:
                    break
            marks = [m for m in batch if m is not None]
            stop = len(marks) != len(batch)
            for attempt in range(MARK_ATTEMPTS if marks else 0):
                try:
                    with self._engine.begin() as conn:
                        for mark in marks:
                            conn.execute(update(EventRow).where(EventRow.id == mark.row_id)
                                         .values(**mark.values))
                    break
                except Exception as exc:  # noqa: BLE001 - best effort, a few tries
                    if attempt + 1 < MARK_ATTEMPTS and not self._closed.wait(1.0):
                        continue
                    log.warning("history: %d row(s) not marked %s: %s", len(marks),
                                "/".join(sorted({m.what for m in marks})), short_error(exc))
                    break
            with self._cond:
                self._done += len(marks)
                self._cond.notify_all()
