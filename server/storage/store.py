"""The history store: durable, bounded, one per server; SQLite by default, PostgreSQL for a clinic.

`History.record` returns only after the row is committed (SQLite: WAL, synchronous=FULL, so a
returned id survives kill -9 and power loss; PostgreSQL: synchronous commit) and raises
`StorageError` naming the database when it cannot write, within a bounded time:

- SQLite: waits at most ICPG_STORAGE_TIMEOUT_S (default 5 s) for another process's write lock;
- PostgreSQL: connect timeout, statement and lock timeouts and TCP user timeout of the same
  ICPG_STORAGE_TIMEOUT_S; a dead connection is dropped and the next call reconnects.

Writes are group-committed (`server.storage.group_commit`): rows recorded together share one
transaction and one fsync, each caller returning once its row is committed. `mark_applied` /
`mark_refused` (best-effort updates of a written row) return at once: they ride in the next
row's transaction or a background thread writes them, so a locked database never delays an
acknowledgement; `page` writes and waits up to 1 s for the marks queued before it.

`status()` is (writable, reason) from real writes: every `record` and a probe that writes and
undoes a row (SQLite: and allocates room beside the file, since a full disk can still take
writes into a reused WAL), at most once a second, in its own thread, so `/api/health` never
waits on it; a change is logged once, not per write (`server.storage.probe`).

Unauthenticated refusals (`record_refusal`) are counted, not stored one row each: per station,
kind and status code, in windows of REFUSAL_WINDOW_S = 60 s, the first REFUSAL_SAMPLES = 5 of a
window are stored as events and the window's total goes to `refusal_windows` when it ends (or
at `close()`). A flood therefore adds at most 6 rows a minute per (kind, status code).

Retention (ICPG_HISTORY_RETENTION_DAYS, default 365; ICPG_HISTORY_RETENTION_ROWS, default 0 = no
row limit) deletes this station's oldest rows at start and then hourly, in batches, from a
background thread (`server.storage.retention`); other stations' rows in a shared database are
theirs to prune.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Engine, func, insert, select
from sqlalchemy.engine import URL
from sqlalchemy.exc import SQLAlchemyError

from server.storage import migrate, probe, retention
from server.storage.database import (StorageError, StoreOptions, database_target, options_from_settings,
                                     parse_url, server_engine, short_error, sqlite_engine, where_of)
from server.storage.events import (MAX_CLIENT_CHARS, MAX_KIND_CHARS, MAX_MESSAGE_CHARS, Event, HistoryItem,
                                   HistoryPage, clean_text, bounded_json, row_item)
from server.storage.lock import FileLock, LockedError
from server.storage.group_commit import GroupCommit, Mark, PendingRow
from server.storage.models import EventRow, RefusalWindow, RowValues

log = logging.getLogger(__name__)
#: how reasons name a database server by its SQLAlchemy dialect
_SERVERS = {"postgresql": "PostgreSQL", "mysql": "MySQL", "mssql": "SQL Server"}

REFUSAL_WINDOW_S = 60.0
REFUSAL_SAMPLES = 5


@dataclass
class _Window:
    start: float
    count: int = 0
    sampled: int = 0
    may_sample: bool = True       # False for a window whose first part was already stored


class History:
    """The session record. Build with `History.from_settings(settings)` (or `open_sqlite` /
    `open_url` with StoreOptions)."""

    def __init__(self, engine: Engine, *, where: str, options: StoreOptions,
                 lock: FileLock | None = None, sqlite_path: Path | None = None) -> None:
        self._engine = engine
        self.where = where
        self.options = options
        self.station = options.station
        self.sqlite_path = sqlite_path
        self._lock = lock
        self._health = probe.Health(self._probe, where=self.where)
        self._windows: dict[tuple[str, int], _Window] = {}
        self._ended: list[tuple[tuple[str, int], _Window]] = []
        # per (kind, status): the newest window start already stored (late refusals of it and
        # of older windows are counted, never sampled again)
        self._stored_until: dict[tuple[str, int], float] = {}
        self._refusal_lock = threading.Lock()
        self._closed = threading.Event()
        self._wake = threading.Event()
        self._last_prune = -math.inf
        self._writes = GroupCommit(engine, EventRow.__table__.insert(), self._closed,
                                   timeout_s=options.timeout_s)
        self._health.start()
        self._thread = threading.Thread(target=self._maintain, name="icpg-storage", daemon=True)
        self._thread.start()
        self._writes.start()

    # ================================================================ opening
    @classmethod
    def from_settings(cls, settings: object) -> "History":
        """Open the database the settings name (ICPG_DATABASE_URL, else the SQLite file
        ICPG_HISTORY_PATH, else `default_sqlite_path()`), upgrade its schema (a SQLite file is
        backed up first) and, for SQLite, take the one-server-per-file lock.

        Raises StorageError (one line naming the path or URL) when it cannot."""
        options = options_from_settings(settings)
        url, path = database_target(settings)
        if path is not None:
            return cls.open_sqlite(path, options)
        return cls.open_url(url, options)

    @classmethod
    def open_sqlite(cls, path: Path, options: StoreOptions) -> "History":
        """Open (creating it and its folder when missing) the SQLite file at `path`."""
        path = Path(os.path.abspath(os.path.expanduser(path)))
        folder = path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StorageError(f"cannot create the history folder {folder}: "
                               f"{exc.strerror or exc}") from None
        if not path.exists():
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o640)
                os.close(fd)
            except OSError as exc:
                why = (f"folder {folder} is not writable" if exc.errno in
                       (errno.EACCES, errno.EPERM, errno.EROFS) else f"in folder {folder}")
                raise StorageError(f"cannot create the history file {path}: {why} "
                                   f"({exc.strerror or exc})") from None
        try:
            lock = FileLock(path)
        except LockedError as exc:
            raise StorageError(str(exc)) from None
        except OSError as exc:
            raise StorageError(f"cannot open the history file {path}: {exc.strerror or exc}") from None
        try:
            engine = sqlite_engine(path, options.timeout_s)
            try:
                result = migrate.upgrade(engine, station=options.station, sqlite_path=path)
            except Exception as exc:  # noqa: BLE001 - one line naming the file
                engine.dispose()
                raise StorageError(f"cannot open or upgrade the history file {path}: "
                                   f"{short_error(exc)}") from None
            if result.before is None:
                log.info("history %s created (schema %s)", path, result.after)
            elif result.changed:
                log.info("history %s upgraded %s -> %s (backup: %s)", path, result.before,
                         result.after, result.backup)
            return cls(engine, where=str(path), options=options, lock=lock, sqlite_path=path)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def open_url(cls, url: str | URL, options: StoreOptions) -> "History":
        """Open the database server at a SQLAlchemy URL (postgresql+psycopg://user@host/db)."""
        parsed, path = parse_url(url)
        if path is not None:
            return cls.open_sqlite(path, options)
        where = where_of(parsed, None)
        try:
            engine = server_engine(parsed, options)
        except Exception as exc:  # noqa: BLE001 - missing driver, bad option
            raise StorageError(f"cannot use the database {where}: {short_error(exc)}") from None
        try:
            result = migrate.upgrade(engine, station=options.station)
        except Exception as exc:  # noqa: BLE001 - one line naming the database
            engine.dispose()
            raise StorageError(f"cannot open or upgrade the database {where}: {short_error(exc)}") from None
        if result.changed:
            log.info("database %s upgraded %s -> %s", where, result.before, result.after)
        return cls(engine, where=where, options=options)

    # ================================================================ writing
    def record(self, event: Event) -> int:
        """Store `event` (cleaned and cut, see server.storage.events) and return its row id once
        the row is committed. Safe from any thread. Raises StorageError naming the database
        when it cannot be written within the storage timeout."""
        return self.committed(self.queue(event))

    def queue(self, event: Event) -> PendingRow:
        """Queue `event` for `record` (returns at once, nothing written yet): rows queued
        together are committed in one transaction, in the order queued (ascending ids); wait
        for it with `committed`. Lets a caller keep its place in line without waiting."""
        return self._writes.queue(self._values(event))

    def committed(self, pending: PendingRow) -> int:
        """The row id of a queued event once committed; StorageError (naming the database) when
        it cannot be written within the storage timeout."""
        try:
            row_id = self._writes.committed(pending)
        except Exception as exc:  # noqa: BLE001 - whatever failed, the row is not durable
            reason = self._describe(exc)
            self._health.wrote(reason)
            raise StorageError(reason) from None
        self._health.wrote(None)
        return int(row_id)

    def mark_applied(self, row_id: int, seq: int, t: float, *, message: str | None = None,
                     new: Mapping[str, object] | None = None, changed: list[str] | None = None) -> None:
        """Best effort: note the loop tick `seq` and loop time `t` (s) at which the command of
        row `row_id` took effect, and optionally the runtime's own message, the setpoint after
        it and the fields that changed. Returns at once (a background thread writes it, so a
        locked database never delays an acknowledgement); never raises."""
        values: RowValues = {"seq": int(seq), "t": float(t) if math.isfinite(t) else None}
        if message is not None:
            values["message"] = clean_text(message, MAX_MESSAGE_CHARS)
        if new is not None:
            values["new"] = bounded_json(new, shape=dict)
        if changed is not None:
            values["changed"] = bounded_json([str(c) for c in changed], shape=list)
        self._writes.mark(Mark(int(row_id), values, "applied"))

    def mark_refused(self, row_id: int, status_code: int, message: str) -> None:
        """Best effort: turn row `row_id` (recorded as accepted before the command was sent)
        into a refusal with `status_code` and `message`, when the command was refused after its
        row was written (the runtime said no, or did not answer). Returns at once, like
        `mark_applied`; never raises."""
        self._writes.mark(Mark(int(row_id), {
            "accepted": False, "status_code": int(status_code),
            "message": clean_text(message, MAX_MESSAGE_CHARS)}, "refused"))

    def record_refusal(self, event: Event) -> None:
        """Count an unauthenticated refusal; store it as an event only when it is among the
        first REFUSAL_SAMPLES of its REFUSAL_WINDOW_S window (see the module docstring).
        Never raises."""
        key = (clean_text(event.kind, MAX_KIND_CHARS), int(event.status_code))
        start = math.floor(event.ts / REFUSAL_WINDOW_S) * REFUSAL_WINDOW_S
        with self._refusal_lock:
            window = self._windows.get(key)
            if window is None or window.start != start:
                if window is not None:
                    self._ended.append((key, window))
                    self._stored_until[key] = max(self._stored_until.get(key, -math.inf),
                                                  window.start)
                window = self._windows[key] = _Window(
                    start, may_sample=start > self._stored_until.get(key, -math.inf))
            window.count += 1
            sample = window.may_sample and window.sampled < REFUSAL_SAMPLES
            if sample:
                window.sampled += 1
        if self._ended:
            self._flush_windows(only_ended=True)
        if sample:                       # never waits for the database: a flood is turned away
            self._writes.post(self._values(event))

    def _flush_windows(self, *, only_ended: bool) -> None:
        now = time.time()
        with self._refusal_lock:
            for key, window in list(self._windows.items()):
                if not only_ended or window.start + REFUSAL_WINDOW_S + 1.0 <= now:
                    self._ended.append((key, window))
                    self._stored_until[key] = max(self._stored_until.get(key, -math.inf),
                                                  window.start)
                    del self._windows[key]
            ended, self._ended = self._ended, []
        if not ended:
            return
        rows = [{"station": self.station, "kind": key[0], "status_code": key[1],
                 "window_start": w.start, "window_s": REFUSAL_WINDOW_S, "count": w.count,
                 "sampled": w.sampled} for key, w in ended]
        try:
            with self._engine.begin() as conn:
                conn.execute(insert(RefusalWindow), rows)
        except (SQLAlchemyError, OSError) as exc:
            log.warning("history: %d refusal count(s) not stored: %s", len(rows), short_error(exc))

    # ================================================================ reading
    def page(self, *, limit: int = 50, offset: int = 0, kind: str | None = None,
             accepted: bool | None = None, all_stations: bool = False) -> HistoryPage:
        """This station's events (every station's with `all_stations`), newest first:
        {"total", "offset", "limit", "items": [{id, ts, station, kind, accepted, status_code,
        client, message, request, changed, previous, new, seq, t}, ...]}; marks queued before
        the call are waited for (at most 1 s). Raises StorageError when the database cannot be
        read."""
        self._writes.wait(1.0)
        where = []
        if not all_stations:
            where.append(EventRow.station == self.station)
        if kind is not None:                  # stored kinds are cleaned: so is the filter
            where.append(EventRow.kind == clean_text(kind, MAX_KIND_CHARS))
        if accepted is not None:
            where.append(EventRow.accepted == bool(accepted))
        try:
            with self._engine.connect() as conn:
                total = conn.execute(select(func.count()).select_from(EventRow).where(*where)).scalar_one()
                rows = conn.execute(select(EventRow.__table__).where(*where)
                                    .order_by(EventRow.id.desc()).limit(limit).offset(offset)).all()
        except Exception as exc:  # noqa: BLE001 - one line naming the database, never a 500
            raise StorageError(f"cannot read the history from {self.where}: {short_error(exc)}") from None
        return {"total": int(total), "offset": offset, "limit": limit,
                "items": [row_item(row._mapping) for row in rows]}

    def between(self, ts_start: float, ts_end: float, *, limit: int = 1000) -> list[HistoryItem]:
        """This station's events with ts_start <= ts <= ts_end (unix s), oldest first, at most
        `limit` (the oldest kept); items as in `page`. Raises StorageError when the database
        cannot be read."""
        self._writes.wait(1.0)
        where = [EventRow.station == self.station, EventRow.ts >= float(ts_start),
                 EventRow.ts <= float(ts_end)]
        try:
            with self._engine.connect() as conn:
                rows = conn.execute(select(EventRow.__table__).where(*where)
                                    .order_by(EventRow.id.asc()).limit(int(limit))).all()
        except Exception as exc:  # noqa: BLE001 - one line naming the database, never a 500
            raise StorageError(f"cannot read the history from {self.where}: {short_error(exc)}") from None
        return [row_item(row._mapping) for row in rows]

    @property
    def engine(self) -> Engine:
        """The SQLAlchemy engine (other stores of the same database share it:
        `server.storage.therapy`)."""
        return self._engine

    def status(self) -> tuple[bool, str | None]:
        """(writable, reason when not), from the last record and the write probe (at most
        PROBE_INTERVAL_S = 1 s old while polled). Never waits on the database."""
        return self._health.status()

    # ================================================================ lifecycle
    def prune(self) -> int:
        """Apply retention to this station's rows now; returns how many events were deleted."""
        return retention.prune(self._engine, self.options, self._closed)

    def close(self) -> None:
        """Store the open refusal counts, stop the background thread, close the database and
        release the SQLite lock. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._wake.set()
        self._writes.close(2 * self.options.timeout_s + 5.0)   # write the queued marks, then stop
        self._thread.join(10.0)
        self._health.close(self.options.timeout_s + 5.0)
        self._flush_windows(only_ended=False)
        self._engine.dispose()
        if self._lock is not None:
            self._lock.release()

    # ================================================================ internals
    def _values(self, event: Event) -> RowValues:
        ts = float(event.ts) if isinstance(event.ts, (int, float)) and math.isfinite(event.ts) \
            else time.time()
        return {"ts": ts, "station": self.station,
                "kind": clean_text(event.kind, MAX_KIND_CHARS), "accepted": bool(event.accepted),
                "status_code": int(event.status_code),
                "client": clean_text(event.client, MAX_CLIENT_CHARS),
                "message": clean_text(event.message, MAX_MESSAGE_CHARS),
                "request": bounded_json(event.request),
                "changed": bounded_json([str(c) for c in event.changed] if isinstance(
                    event.changed, (list, tuple)) else event.changed, shape=list),
                "previous": bounded_json(event.previous, shape=dict),
                "new": bounded_json(event.new, shape=dict)}

    def _describe(self, exc: BaseException) -> str:
        text = short_error(exc)
        if "locked" in text or "busy" in text:
            text += f" (waited {self.options.timeout_s:g} s for another process's write lock)"
        elif self.sqlite_path is None and probe.unreachable(exc):
            name = self._engine.dialect.name
            text = f"{_SERVERS.get(name, name)} unreachable: {text}"
        elif self.sqlite_path is not None and ("readonly" in text or "read-only" in text
                                               or "unable to open" in text):
            folder = self.sqlite_path.parent
            if not os.access(self.sqlite_path, os.W_OK):
                text += " (the file is read-only)"
            elif not os.access(folder, os.W_OK):
                text += f" (folder {folder} is not writable: SQLite keeps its -wal and -shm files there)"
        return f"cannot write the history to {self.where}: {text}"

    def _probe(self) -> str | None:
        """The health probe: None when a real write succeeded, else why not (see
        server.storage.probe)."""
        try:
            with self._engine.begin() as conn:
                probe.write_probe_row(conn, self.station)
        except Exception as exc:  # noqa: BLE001 - any failure means not writable
            return self._describe(exc)
        full = probe.space_problem(self.sqlite_path) if self.sqlite_path is not None else None
        return None if full is None else f"cannot write the history to {self.where}: {full}"

    def _maintain(self) -> None:
        """Background: store ended refusal windows, retention (the probe has its own thread)."""
        while not self._closed.is_set():
            try:
                self._flush_windows(only_ended=True)
                due = time.monotonic() - self._last_prune >= retention.RETENTION_INTERVAL_S
                if due and self._health.ok():
                    self._last_prune = time.monotonic()
                    self.prune()
            except Exception:  # noqa: BLE001 - the thread must keep running
                log.exception("history: background maintenance failed; retrying")
            self._wake.wait(REFUSAL_WINDOW_S / 4)
            self._wake.clear()
