"""The history's health with real parts: a SQLite file on a 1 MiB tmpfs that is filled up and
freed again (also once the WAL has been restarted, when SQLite still takes writes on the full
disk), and a PostgreSQL server stopped with `pg_ctl stop -m immediate` and restarted. Each
change of `status()` is logged once, never once per write."""

from __future__ import annotations

import errno
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Iterator

import pytest

from server.config import Settings
from server.storage import Event, History, StorageError
from server.storage.probe import PROBE_INTERVAL_S
from tests.pg_support import pg_cluster  # noqa: F401 - the session fixture

DISK_BYTES = 1024 * 1024


@pytest.fixture
def small_disk() -> Iterator[Path]:
    """A fresh 1 MiB tmpfs (skipped where mounting is not permitted), unmounted afterwards."""
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount/umount to make a small tmpfs")
    folder = Path(tempfile.mkdtemp(prefix="icpg-small-disk-"))
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK_BYTES},mode=0755", "tmpfs",
                           str(folder)], capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        folder.rmdir()
        pytest.skip(f"cannot mount a {DISK_BYTES // 1024} KiB tmpfs (needs root or CAP_SYS_ADMIN): "
                    f"{(done.stderr or done.stdout).strip()}")
    try:
        yield folder
    finally:
        if subprocess.run(["umount", str(folder)], capture_output=True, timeout=30).returncode:
            subprocess.run(["umount", "-l", str(folder)], capture_output=True, timeout=30)
        folder.rmdir()


def _fill(folder: Path) -> Path:
    """Write a file into `folder` until its filesystem has no byte left; returns the file."""
    filler = folder / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        for chunk in (b"\0" * 65536, b"\0" * 512):
            try:
                while True:
                    os.write(fd, chunk)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
    finally:
        os.close(fd)
    return filler


def _open_sqlite(path: Path) -> History:
    return History.from_settings(Settings(console=False, history_path=path, station="health",
                                          history_retention_days=0, storage_timeout_s=2))


def _event(i: int) -> Event:
    return Event(kind="command", accepted=True, client="test", message=f"cmd {i}")


def _wait_status(history: History, ok: bool,
                 within_s: float) -> tuple[tuple[bool, str | None], float]:
    """Poll status() (every 20 ms) until its `writable` is `ok`; (status, seconds it took)."""
    start = time.monotonic()
    while True:
        status = history.status()
        took = time.monotonic() - start
        if status[0] is ok or took > within_s:
            return status, took
        time.sleep(0.02)


def _lines(caplog: pytest.LogCaptureFixture, prefix: str) -> int:
    return sum(1 for r in caplog.records if r.getMessage().startswith(prefix))


def test_a_full_disk_is_reported_once_refuses_writes_and_recovers_once(small_disk, caplog):
    caplog.set_level(logging.INFO, logger="server.storage")
    path = small_disk / "history.sqlite3"
    history = _open_sqlite(path)
    try:
        history.record(_event(0))
        assert history.status() == (True, None)
        filler = _fill(small_disk)
        (ok, reason), took = _wait_status(history, False, within_s=3.0)
        assert ok is False and "full" in reason and str(path) in reason, (reason, took)
        for i in range(20):
            with pytest.raises(StorageError, match="full"):
                history.record(_event(i + 1))
        time.sleep(2.5 * PROBE_INTERVAL_S)          # the probe runs every second meanwhile
        assert history.status()[0] is False
        assert _lines(caplog, "history not writable") == 1
        assert _lines(caplog, "history writable again") == 0
        filler.unlink()
        (ok, reason), took = _wait_status(history, True, within_s=3.0)
        assert (ok, reason) == (True, None), (reason, took)
        row = history.record(_event(99))
        assert history.page(limit=1)["items"][0]["id"] == row
        assert _lines(caplog, "history not writable") == 1
        assert _lines(caplog, "history writable again") == 1
    finally:
        history.close()


def test_a_full_disk_is_reported_while_the_restarted_wal_still_takes_writes(small_disk, caplog):
    caplog.set_level(logging.INFO, logger="server.storage")
    history = _open_sqlite(small_disk / "history.sqlite3")
    try:
        for i in range(30):
            history.record(_event(i))
        with history.engine.connect() as conn:         # what auto-checkpoints do on a long run
            busy, _, _ = conn.exec_driver_sql("PRAGMA wal_checkpoint(RESTART)").one()
        assert busy == 0
        history.record(_event(30))                     # writes from the WAL's first frame again
        filler = _fill(small_disk)
        (ok, reason), _ = _wait_status(history, False, within_s=3.0)
        assert ok is False and "full" in reason, reason
        stored = 0
        for i in range(20):                            # the reused WAL has room for these ...
            history.record(_event(31 + i))
            stored += 1
            time.sleep(0.05)
        assert stored == 20
        assert history.status()[0] is False            # ... but the disk is still full
        assert _lines(caplog, "history not writable") == 1
        assert _lines(caplog, "history writable again") == 0
        filler.unlink()
        (ok, reason), _ = _wait_status(history, True, within_s=3.0)
        assert (ok, reason) == (True, None), reason
        assert _lines(caplog, "history writable again") == 1
        assert history.page(limit=1)["total"] == 51
    finally:
        history.close()


def test_a_stopped_postgresql_is_reported_within_the_timeout_and_recovers(pg_cluster, caplog):
    caplog.set_level(logging.INFO, logger="server.storage")
    url = pg_cluster.create_database("health_stop")
    history = History.from_settings(Settings(console=False, database_url=url, station="clinic-h",
                                             history_retention_days=0, storage_timeout_s=2))
    timeout_s = history.options.timeout_s
    try:
        history.record(_event(0))
        assert history.status() == (True, None)
        pg_cluster.stop_immediate()
        try:
            (ok, reason), took = _wait_status(history, False, within_s=timeout_s + 1.0)
            assert ok is False and took <= timeout_s, (reason, took)
            assert "PostgreSQL unreachable" in reason and "health_stop" in reason, reason
            for i in range(5):
                start = time.monotonic()
                with pytest.raises(StorageError, match="PostgreSQL unreachable"):
                    history.record(_event(i + 1))
                assert time.monotonic() - start <= timeout_s + 1.0
            assert _lines(caplog, "history not writable") == 1
        finally:
            pg_cluster.start()
        (ok, reason), took = _wait_status(history, True, within_s=10.0)
        assert (ok, reason) == (True, None), (reason, took)
        history.record(_event(9))
        assert history.page()["total"] == 2
        assert _lines(caplog, "history not writable") == 1
        assert _lines(caplog, "history writable again") == 1
    finally:
        history.close()
