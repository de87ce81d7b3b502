"""Group commit: every write of the history in as few transactions (and fsyncs) as it can.

Two kinds of writes are queued here: event rows to insert, whose callers wait until the row is
committed (`queue`, then `committed`: the command path's durable row), and best-effort marks of rows already
written (`mark`: applied or refused), which return at once. Whoever needs a write first takes
the write lock and commits everything queued by then in one transaction: the rows in the order
they were queued (so their ids ascend in that order), then the marks. A caller that finds its
row committed by another while it waited for the lock returns at once. So N commands arriving
together cost one fsync, not N, and a mark rides in the next command's transaction instead of
taking the database's write lock just before it.

Marks nobody's transaction took, and rows nobody waits for (`post`: sampled refusals), are
written by the background thread after MARK_DELAY_S (or at once by `wait`, which readers call to
see them). A batch that fails fails each of its rows, at once, with the database's error (the
rows are cleaned before they are queued, so what fails a batch is the database: locked, full,
unreachable); trying them again one by one would make each caller wait the storage timeout
twice. A row still queued when the storage timeout has passed since it was queued (it waited
behind a transaction that took that long) fails without being tried, with the error that
transaction met. Marks that fail are tried MARK_ATTEMPTS times, 1 s apart, then given up with a
warning (never raised).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from sqlalchemy import Connection, Engine, Insert, Update, bindparam, update

from server.storage.database import short_error
from server.storage.models import EventRow, RowValues

log = logging.getLogger(__name__)

#: tries of a best-effort mark (1 s apart) before it is given up with a warning
MARK_ATTEMPTS = 3
#: how long a mark waits for a row's transaction to ride in before its own is written, s
MARK_DELAY_S = 0.005


@dataclass(frozen=True)
class Mark:
    """A queued best-effort update of one event row (`what`: applied or refused)."""

    row_id: int
    values: RowValues
    what: str


@dataclass(eq=False)
class PendingRow:
    """A row queued for insertion and what became of it (set by whoever committed it)."""

    values: RowValues
    #: a caller waits for it (`committed`); else whoever writes next, or the background thread
    waited: bool = True
    #: time.monotonic() when it was queued
    queued_at: float = field(default_factory=time.monotonic)
    row_id: int | None = None
    error: BaseException | None = None
    done: bool = False


@dataclass(eq=False)
class _Marks:
    """Marks taken from the queue together, and how often they were tried."""

    marks: list[Mark]
    attempts: int = 0


class GroupCommit:
    """The write queue of one history on `engine`, until `close()`. `statement` inserts one
    event row (a prepared `insert(table)`, its values bound per row); `closed` is the store's:
    once set, no mark is taken and failed marks are not tried again; `timeout_s` is the storage
    timeout (s): a row queued longer than that fails untried."""

    def __init__(self, engine: Engine, statement: Insert, closed: threading.Event, *,
                 timeout_s: float) -> None:
        self._engine = engine
        self._timeout_s = timeout_s
        #: what the last failed transaction met (given to rows that waited out the timeout)
        self._last_error: BaseException | None = None
        self._statement = statement
        self._closed = closed
        self._write_lock = threading.Lock()       # one transaction at a time
        self._queue_lock = threading.Condition()  # guards the queues and the mark counters
        self._rows: deque[PendingRow] = deque()
        self._marks: deque[Mark] = deque()
        self._retry: list[_Marks] = []
        self._unwaited = 0                        # queued rows nobody waits for
        self._updates: dict[frozenset[str], Update] = {}
        self._marks_queued = 0
        self._marks_done = 0
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="icpg-storage-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    # ---------------------------------------------------------------- the callers
    def queue(self, values: RowValues) -> PendingRow:
        """Queue one event row (returns at once): rows are committed in the order queued;
        `committed(row)` waits for it."""
        row = PendingRow(values)
        with self._queue_lock:
            self._rows.append(row)
        return row

    def post(self, values: RowValues) -> None:
        """Queue a row nobody waits for (returns at once): written with the next transaction,
        or by the background thread after MARK_DELAY_S; a failure is logged, never raised."""
        row = PendingRow(values, waited=False)
        with self._queue_lock:
            self._rows.append(row)
            self._unwaited += 1
            self._queue_lock.notify_all()

    def committed(self, row: PendingRow) -> int:
        """The id of a queued row once it is committed (committing what is queued when no
        other caller is); raises what the database raised when it could not be."""
        with self._write_lock:
            if not row.done:          # nobody took it while this caller waited: lead a batch
                self._write_batch()
        if row.error is not None:
            raise row.error
        assert row.row_id is not None
        return row.row_id

    def mark(self, mark: Mark) -> None:
        """Queue `mark` (returns at once); after close, only warn that the row is not marked."""
        if self._closed.is_set():
            log.warning("history closed: row %d not marked %s", mark.row_id, mark.what)
            return
        with self._queue_lock:
            self._marks.append(mark)
            self._marks_queued += 1
            self._queue_lock.notify_all()

    def wait(self, timeout: float) -> None:
        """Write the marks queued so far now (unless a transaction is writing them), and wait
        at most `timeout` s until each is written or given up."""
        with self._queue_lock:
            target = self._marks_queued
        if self._write_lock.acquire(timeout=timeout):
            try:
                self._write_batch()
            finally:
                self._write_lock.release()
        with self._queue_lock:
            self._queue_lock.wait_for(lambda: self._marks_done >= target, timeout)

    def close(self, timeout: float) -> None:
        """Write what is queued, then stop the thread (waiting at most `timeout` s)."""
        with self._queue_lock:
            self._stopping = True
            self._queue_lock.notify_all()
        self._thread.join(timeout)

    # ---------------------------------------------------------------- writing
    def _take(self) -> tuple[list[PendingRow], _Marks | None]:
        with self._queue_lock:
            rows = list(self._rows)
            self._rows.clear()
            marks = _Marks(list(self._marks)) if self._marks else None
            self._marks.clear()
        return rows, marks

    def _write_batch(self) -> None:
        """Commit everything queued in one transaction (write lock held)."""
        rows, marks = self._take()
        if self._last_error is not None:          # the rows that waited out the timeout
            stale = time.monotonic() - self._timeout_s
            for row in [r for r in rows if r.queued_at < stale]:
                self._finish(row, None, self._last_error)
            rows = [r for r in rows if not r.done]
        if not rows and marks is None:
            return
        try:
            with self._engine.begin() as conn:
                ids = [self._insert(conn, row.values) for row in rows]
                if marks is not None:
                    self._update(conn, marks.marks)
        except Exception as exc:  # noqa: BLE001 - the database's: every row of it fails
            self._last_error = exc
            for row in rows:
                self._finish(row, None, exc)
            if marks is not None:                  # tried again later, not now (lock held)
                self._marks_failed(marks, exc)
            return
        self._last_error = None
        for row, row_id in zip(rows, ids):
            self._finish(row, row_id, None)
        if marks is not None:
            self._marks_written(marks.marks)

    def _write_marks(self, marks: _Marks) -> None:
        """Marks in a transaction of their own; tried again later (1 s) when it fails."""
        try:
            with self._engine.begin() as conn:
                self._update(conn, marks.marks)
        except Exception as exc:  # noqa: BLE001 - best effort, a few tries
            self._marks_failed(marks, exc)
            return
        self._marks_written(marks.marks)

    def _marks_failed(self, marks: _Marks, exc: BaseException) -> None:
        marks.attempts += 1
        if marks.attempts < MARK_ATTEMPTS and not self._closed.is_set():
            with self._queue_lock:
                self._retry.append(marks)
                self._queue_lock.notify_all()
            return
        log.warning("history: %d row(s) not marked %s: %s", len(marks.marks),
                    "/".join(sorted({m.what for m in marks.marks})), short_error(exc))
        self._marks_written(marks.marks)

    def _insert(self, conn: Connection, values: RowValues) -> int:
        return int(conn.execute(self._statement, values).inserted_primary_key[0])

    def _update(self, conn: Connection, marks: list[Mark]) -> None:
        for mark in marks:
            conn.execute(self._update_of(frozenset(mark.values)), {"row_id": mark.row_id, **mark.values})

    def _update_of(self, columns: frozenset[str]) -> Update:
        """One prepared UPDATE per set of columns marked (a handful): compiled once, its values
        bound per row, instead of a statement built and compiled for every mark."""
        statement = self._updates.get(columns)
        if statement is None:
            table = EventRow.__table__
            statement = self._updates[columns] = (
                update(table).where(table.c.id == bindparam("row_id"))
                .values({name: bindparam(name) for name in sorted(columns)}))
        return statement

    def _finish(self, row: PendingRow, row_id: int | None, error: BaseException | None) -> None:
        row.row_id, row.error, row.done = row_id, error, True
        if not row.waited:
            with self._queue_lock:
                self._unwaited -= 1
            if error is not None:
                log.warning("history: a %s row was not stored: %s", row.values.get("kind"),
                            short_error(error))

    def _marks_written(self, marks: list[Mark]) -> None:
        with self._queue_lock:
            self._marks_done += len(marks)
            self._queue_lock.notify_all()

    # ---------------------------------------------------------------- background
    def _run(self) -> None:
        """Write the marks no row's transaction took (after MARK_DELAY_S) and try failed ones
        again (1 s later), until close(), which writes what is left."""
        while True:
            with self._queue_lock:
                self._queue_lock.wait_for(lambda: self._marks or self._retry or self._unwaited
                                          or self._stopping)
                stopping = self._stopping
                retry, self._retry = self._retry, []
            if not stopping:                  # returns at once once the store is closed
                self._closed.wait(1.0 if retry else MARK_DELAY_S)
            with self._write_lock:
                for batch in retry:
                    self._write_marks(batch)
                self._write_batch()              # rows nobody waits for, and the marks
            if stopping:
                with self._queue_lock:
                    if not self._marks and not self._retry and not self._rows:
                        return
