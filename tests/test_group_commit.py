"""Group commit of the history (`server.storage.group_commit`): rows recorded together from many
threads share one transaction, keep their order, and each caller still gets its own row only
once it is committed; marks ride in a row's transaction; a failing batch fails each row for
itself. The database is held by a real second SQLite connection, so nothing is timed."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import event

from server.storage import Event, History, StorageError, StoreOptions, group_commit


def _event(k: int) -> Event:
    return Event(kind="command", accepted=True, client=f"thread {k}", message=f"row {k}",
                 request={"k": k}, previous={})


def _commits(history: History) -> list[int]:
    """A counter of the committed transactions that wrote event rows (the health probe's and
    the retention's transactions aside)."""
    counts = [0]

    def wrote(conn, cursor, statement, *args) -> None:
        if statement.lstrip().upper().startswith(("INSERT INTO EVENTS", "UPDATE EVENTS")):
            conn.info["wrote_events"] = True

    def committed(conn) -> None:
        if conn.info.pop("wrote_events", False):
            counts[0] += 1

    event.listen(history.engine, "after_cursor_execute", wrote)
    event.listen(history.engine, "commit", committed)
    return counts


def _wait_until(predicate, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.005)


@pytest.fixture()
def history(tmp_path: Path):
    h = History.open_sqlite(tmp_path / "h.sqlite3", StoreOptions(station="test", timeout_s=10.0))
    yield h
    h.close()


def _hold_database(path: Path) -> sqlite3.Connection:
    """A second connection that holds the write lock until rolled back."""
    other = sqlite3.connect(path, timeout=1.0, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    return other


def test_rows_queued_together_share_one_transaction_in_their_order(history: History,
                                                                   tmp_path: Path):
    other = _hold_database(tmp_path / "h.sqlite3")
    commits = _commits(history)
    first = history.queue(_event(0))
    leader = threading.Thread(target=lambda: results.__setitem__(0, history.committed(first)))
    results: dict[int, int] = {}
    leader.start()                          # it waits for the database held by `other`
    _wait_until(lambda: history._writes._write_lock.locked())
    pending = [history.queue(_event(k)) for k in range(1, 20)]
    threads = [threading.Thread(target=lambda k=k, p=p: results.__setitem__(k, history.committed(p)))
               for k, p in enumerate(pending, start=1)]
    for t in threads:
        t.start()
    other.rollback()
    other.close()
    for t in [leader, *threads]:
        t.join(30)
    ids = [results[k] for k in range(20)]
    assert ids == sorted(ids) and len(set(ids)) == 20       # every caller its own row, in order
    assert commits[0] <= 2                # the leader's row, then the 19 queued behind it
    items = history.page(limit=50)["items"]
    assert [i["message"] for i in reversed(items)] == [f"row {k}" for k in range(20)]


def test_a_mark_rides_in_the_next_rows_transaction(history: History, monkeypatch):
    monkeypatch.setattr(group_commit, "MARK_DELAY_S", 60.0)   # the background thread waits
    row = history.record(_event(0))
    commits = _commits(history)
    history.mark_applied(row, 7, 1.5, message="applied")
    history.record(_event(1))               # takes the mark queued before it
    assert commits[0] == 1
    history.mark_applied(row + 1, 8, 1.6, message="applied too")
    items = {i["id"]: i for i in history.page()["items"]}    # a read writes what is queued
    assert items[row]["seq"] == 7 and items[row]["message"] == "applied"
    assert items[row + 1]["seq"] == 8 and commits[0] == 2


def test_a_failed_batch_fails_each_of_its_rows_with_the_databases_error(tmp_path: Path):
    h = History.open_sqlite(tmp_path / "h.sqlite3", StoreOptions(station="test", timeout_s=0.3))
    try:
        other = _hold_database(tmp_path / "h.sqlite3")
        pending = [h.queue(_event(k)) for k in range(5)]
        errors: list[str] = []

        def wait(p):
            try:
                h.committed(p)
            except StorageError as exc:
                errors.append(str(exc))

        threads = [threading.Thread(target=wait, args=(p,)) for p in pending]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert len(errors) == 5 and all("locked" in e for e in errors), errors
        other.rollback()
        other.close()
        assert h.record(_event(9)) > 0       # the database free again: rows are written
        assert h.status()[0]
    finally:
        h.close()
