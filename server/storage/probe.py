"""The history's health: whether it can be written now, judged by real writes.

`Health` keeps (writable, reason) from two sources: the outcome of every `History.record` and a
write probe. The probe runs in its own thread, at most once per PROBE_INTERVAL_S (1 s): while
the history is writable only when someone asked `status()` and the last result is older than
that, and every second while it is not (so a recovery is seen, and logged, even if nobody
asks). `status()` never waits for the probe; the probe itself is bounded by the storage
timeout (SQLite busy timeout, PostgreSQL connect/statement/lock timeouts). Each change is
logged once ("history not writable: ..." / "history writable again: ..."), never per write.

The probe (see `write_probe_row` and `space_problem`) is what a record needs, undone:

- one row of `events` inserted and deleted again in one transaction, with this station's own
  negative id, so it is never visible, never takes an id of the sequence, and stations sharing a
  PostgreSQL database never wait on each other's probe. An UPDATE of no row (the old probe)
  writes nothing and succeeds on a full disk;
- SQLite only: SPACE_PROBE_BYTES allocated in a scratch file beside the database and freed.
  Measured on a full tmpfs: once a checkpoint has restarted the WAL, SQLite overwrites the
  WAL's old frames, so every write (inserts included, 200 records in a row) still succeeds with
  0 bytes free, until the WAL passes its old size. Only a fresh allocation fails reliably on a
  full disk (or over a quota, or into blocks reserved for root that this process cannot use).

A probe failure is cleared only by a successful probe, so records that still succeed on a full
disk (the reused WAL) do not flip the status back and forth; a failed record is cleared by a
successful record or by a probe that succeeded after it.
"""

from __future__ import annotations

import errno
import logging
import os
import threading
import time
import zlib
from pathlib import Path
from typing import Callable

from sqlalchemy import Connection, delete, insert
from sqlalchemy.exc import DBAPIError, OperationalError

from server.storage.models import EventRow

log = logging.getLogger(__name__)

#: seconds: the oldest result `status()` returns without asking for a new probe; also the
#: shortest time between two probes
PROBE_INTERVAL_S = 1.0
#: bytes the SQLite probe must be able to allocate beside the database: room for a large
#: record's WAL frames (its row, overflow pages of its JSON, index pages)
SPACE_PROBE_BYTES = 256 * 1024
#: PostgreSQL SQLSTATEs of a server that went away (admin/crash shutdown, cannot connect now)
_GONE_STATES = {"57P01", "57P02", "57P03"}


def probe_id(station: str) -> int:
    """The id (< 0) of this station's probe row in `events`; never committed."""
    return -1 - zlib.crc32(station.encode("utf-8", "replace")) % (1 << 30)


def write_probe_row(conn: Connection, station: str) -> None:
    """Insert this station's probe row into `events` and delete it again, on `conn` inside a
    transaction: the same table and indexes `record` writes, and nothing left behind."""
    row_id = probe_id(station)
    conn.execute(insert(EventRow).values(
        id=row_id, ts=time.time(), station=station, kind="probe", accepted=False,
        status_code=0, client="", message="", request={}, changed=[], previous={},
        new={}))
    conn.execute(delete(EventRow).where(EventRow.id == row_id))


def space_problem(db_path: Path) -> str | None:
    """Why the filesystem of the SQLite file `db_path` has no room for SPACE_PROBE_BYTES more
    (disk full, quota), or None when it has, or when the check cannot tell (folder not
    writable, no fallocate: the database write of the probe answers for those)."""
    scratch = db_path.with_name(db_path.name + "-probe")
    try:
        fd = os.open(scratch, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
    except OSError as exc:
        return _full(exc, db_path)
    try:
        os.posix_fallocate(fd, 0, SPACE_PROBE_BYTES)
    except OSError as exc:
        return _full(exc, db_path)
    finally:
        os.close(fd)
        try:
            os.unlink(scratch)
        except OSError:
            pass
    return None


def _full(exc: OSError, db_path: Path) -> str | None:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"disk full: no room for {SPACE_PROBE_BYTES // 1024} KiB more in "
                f"{db_path.parent} ({exc.strerror})")
    return None


def unreachable(exc: BaseException) -> bool:
    """Whether a database server's error says it cannot be reached (refused, timed out, gone),
    rather than that it refused this write. Not for SQLite's errors."""
    if not isinstance(exc, DBAPIError):
        return False
    orig = exc.orig
    state = getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)
    if exc.connection_invalidated or (state and (state[:2] == "08" or state in _GONE_STATES)):
        return True
    return state is None and isinstance(exc, OperationalError)   # a client-side failure


class Health:
    """(writable, reason) of one store. `probe()` returns None when a real write succeeded,
    else the reason (one line); it is called by `start()` and then by this object's thread."""

    def __init__(self, probe: Callable[[], str | None], *, where: str,
                 interval_s: float = PROBE_INTERVAL_S) -> None:
        self._probe = probe
        self.where = where
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self._probe_reason: str | None = None
        self._write_reason: str | None = None
        self._write_failed_at = -float("inf")    # monotonic s of the last failed record
        self._probed_at = -float("inf")          # monotonic s the last probe ended
        self._ok = True                          # as last logged
        self._asked = threading.Event()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="icpg-storage-probe", daemon=True)

    def start(self) -> None:
        """Probe once now (the caller waits, at most the storage timeout), then in the thread."""
        self.probe_now()
        self._thread.start()

    def status(self) -> tuple[bool, str | None]:
        """(writable, reason when not), at most `interval_s` old while someone keeps asking
        (plus the probe's own duration). Never waits: a stale result asks the thread."""
        with self._lock:
            ok, reason = self._current()
            stale = time.monotonic() - self._probed_at >= self.interval_s
        if stale:
            self._asked.set()
        return ok, reason

    def ok(self) -> bool:
        """Writable as far as known now; unlike `status()`, never asks for a probe."""
        with self._lock:
            return self._current()[0]

    def wrote(self, reason: str | None) -> None:
        """A record committed (None) or failed (its reason)."""
        with self._lock:
            self._write_reason = reason
            if reason is not None:
                self._write_failed_at = time.monotonic()
        if reason is not None:
            self._asked.set()                    # probe every second until it recovers
        self._log_change()

    def probe_now(self) -> None:
        """Run the probe in this thread and take its result."""
        started = time.monotonic()
        try:
            reason = self._probe()
        except Exception as exc:  # noqa: BLE001 - a broken probe must not stop the thread
            reason = f"cannot write the history to {self.where}: probe failed: {exc}"
        with self._lock:
            self._probe_reason = reason
            # a real write succeeded: records that failed before it started are history
            if reason is None and self._write_failed_at <= started:
                self._write_reason = None
            self._probed_at = time.monotonic()
        self._log_change()

    def close(self, timeout_s: float) -> None:
        """Stop the thread (waiting at most `timeout_s` s for a probe in progress)."""
        self._closed.set()
        self._asked.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _current(self) -> tuple[bool, str | None]:
        reason = self._probe_reason or self._write_reason
        return reason is None, reason

    def _log_change(self) -> None:
        with self._lock:
            ok, reason = self._current()
            changed, self._ok = ok != self._ok, ok
        if changed and ok:
            log.warning("history writable again: %s", self.where)
        elif changed:
            log.error("history not writable: %s", reason)

    def _run(self) -> None:
        while not self._closed.is_set():
            if self.ok():
                self._asked.wait()               # writable: probe only when asked
            self._asked.clear()
            rest = self._probed_at + self.interval_s - time.monotonic()
            if self._closed.wait(max(rest, 0.0)):   # at most one probe per interval
                return
            self.probe_now()
