"""The session record: accepted commands and refusals in an embedded SQLite database.

Writers (the loop thread included) only put a record on a queue; one writer thread owns the
write connection and commits in batches, so recording never blocks the loop. Readers open
their own connection (WAL mode lets them read while the writer writes) and can wait until
everything queued before their request has been written, so a page of history always shows
the command that was just accepted.
"""

from __future__ import annotations

import json
import logging
import queue
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS events (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    ts          REAL    NOT NULL,      -- unix time, s
    kind        TEXT    NOT NULL,      -- command, mode, hold, resume, program, program_step, ...
    accepted    INTEGER NOT NULL,      -- 1 accepted, 0 refused
    status_code INTEGER NOT NULL,      -- HTTP-style: 200 accepted, 401/409/422 refused
    client      TEXT    NOT NULL,
    message     TEXT    NOT NULL,
    request     TEXT    NOT NULL,      -- JSON: what the client asked for
    changed     TEXT    NOT NULL,      -- JSON list of the fields that changed
    previous    TEXT    NOT NULL,      -- JSON: motion/period/gamma/held before
    new         TEXT    NOT NULL       -- JSON: motion/period/gamma/held after
);
CREATE INDEX IF NOT EXISTS events_ts ON events (ts);
"""

_COLUMNS = ("id", "ts", "kind", "accepted", "status_code", "client", "message", "request",
            "changed", "previous", "new")
_JSON_COLUMNS = ("request", "changed", "previous", "new")


@dataclass
class Event:
    """One record of the session history."""

    kind: str
    accepted: bool
    client: str
    message: str = ""
    status_code: int = 200
    request: dict[str, Any] = field(default_factory=dict)
    changed: list[str] = field(default_factory=list)
    previous: dict[str, Any] = field(default_factory=dict)
    new: dict[str, Any] = field(default_factory=dict)
    ts: float = field(default_factory=time.time)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class History:
    """SQLite-backed event log with a background writer thread.

    Args:
        path: database file (created with its parent folder when missing).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as conn:          # create the schema before anything is queued
            conn.execute("PRAGMA journal_mode=WAL")
            conn.executescript(SCHEMA)
        self._queue: queue.SimpleQueue[Event | None] = queue.SimpleQueue()
        self._cond = threading.Condition()
        self._queued = 0      # records put on the queue
        self._written = 0     # records committed (or dropped after a write error)
        self._write_errors = 0
        self._thread: threading.Thread | None = None
        self._closed = False

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, timeout=5.0, check_same_thread=False)
        conn.execute("PRAGMA busy_timeout=5000")
        return conn

    # -- writing ------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._writer, name="icpg-history", daemon=True)
            self._thread.start()

    def record(self, event: Event) -> None:
        """Queue one event (never blocks on the database; safe from any thread)."""
        if self._closed:
            log.warning("history closed; dropping %s event", event.kind)
            return
        with self._cond:
            self._queued += 1
        self._queue.put(event)

    def _writer(self) -> None:
        conn = self._connect()
        try:
            stop = False
            while not stop:
                batch = [self._queue.get()]
                while True:                           # drain whatever else is waiting
                    try:
                        batch.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                events = [e for e in batch if e is not None]
                stop = len(events) != len(batch)
                if events:
                    self._write(conn, events)
        finally:
            conn.close()

    def _write(self, conn: sqlite3.Connection, events: list[Event]) -> None:
        rows = [(e.ts, e.kind, int(e.accepted), int(e.status_code), e.client, e.message,
                 json.dumps(e.request), json.dumps(e.changed), json.dumps(e.previous),
                 json.dumps(e.new)) for e in events]
        try:
            with conn:
                conn.executemany(
                    "INSERT INTO events (ts, kind, accepted, status_code, client, message, "
                    "request, changed, previous, new) VALUES (?,?,?,?,?,?,?,?,?,?)", rows)
        except (sqlite3.Error, TypeError, ValueError):
            self._write_errors += len(events)
            log.exception("history: could not write %d event(s)", len(events))
        with self._cond:
            self._written += len(events)
            self._cond.notify_all()

    def flush(self, timeout: float = 2.0) -> bool:
        """Wait until every event queued so far is written. Returns False on timeout."""
        with self._cond:
            target = self._queued
            if self._thread is None or not self._thread.is_alive():
                return self._written >= target
            return self._cond.wait_for(lambda: self._written >= target, timeout)

    def close(self, timeout: float = 5.0) -> None:
        """Write everything queued, then stop the writer thread."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout)

    @property
    def write_errors(self) -> int:
        return self._write_errors

    # -- reading ------------------------------------------------------------------------
    def page(self, *, limit: int = 50, offset: int = 0, kind: str | None = None,
             accepted: bool | None = None, wait: float = 1.0) -> dict[str, Any]:
        """Newest-first page of events: {"total", "offset", "limit", "items": [...]}."""
        self.flush(wait)
        where, args = [], []
        if kind is not None:
            where.append("kind = ?")
            args.append(kind)
        if accepted is not None:
            where.append("accepted = ?")
            args.append(int(accepted))
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        conn = self._connect()
        try:
            total = conn.execute(f"SELECT COUNT(*) FROM events{clause}", args).fetchone()[0]
            rows = conn.execute(
                f"SELECT {', '.join(_COLUMNS)} FROM events{clause} ORDER BY id DESC LIMIT ? OFFSET ?",
                [*args, limit, offset]).fetchall()
        finally:
            conn.close()
        items = []
        for row in rows:
            item = dict(zip(_COLUMNS, row))
            item["accepted"] = bool(item["accepted"])
            for key in _JSON_COLUMNS:
                item[key] = json.loads(item[key])
            items.append(item)
        return {"total": total, "offset": offset, "limit": limit, "items": items}
