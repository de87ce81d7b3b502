"""One server per SQLite file: an exclusive `flock` on the database file itself.

The lock is taken on a file descriptor of the database (opened read-only when the file is
read-only), so it needs no extra file and works in a read-only folder. It is independent of
SQLite's own POSIX locks, so readers (`icpg db export`, `sqlite3`) are not blocked. The kernel
drops it when the process ends, even by kill -9, so a stale lock cannot outlive its server.
The holder's pid is read from /proc/locks (Linux); elsewhere the message says "another process".
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path


class LockedError(Exception):
    """The file is locked by another open file; `pid` is the holder when it could be found."""

    def __init__(self, path: Path, pid: int | None) -> None:
        if pid is not None and pid == os.getpid():
            who = f"this process (pid {pid}: an earlier store on it was not closed)"
        else:
            who = f"another process (pid {pid})" if pid is not None else "another process"
        super().__init__(f"{path} is in use by {who}: one icpg server per SQLite file; stop it, "
                         f"or give this one another file (ICPG_HISTORY_PATH) or a database "
                         f"server (ICPG_DATABASE_URL)")
        self.path = path
        self.pid = pid


def _holder(fd: int) -> int | None:
    """The pid holding an flock on the file behind `fd`, from /proc/locks (None if unknown)."""
    st = os.fstat(fd)
    want = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        # "1: FLOCK  ADVISORY  WRITE 1234 08:01:5678 0 EOF"; blocked waiters carry "->"
        if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
            continue
        if parts[5].lower() == want.lower():
            try:
                return int(parts[4])
            except ValueError:
                return None
    return None


class FileLock:
    """Hold an exclusive flock on `path` (which must exist) until `release()`.

    Raises LockedError when another open file holds it; OSError when the file cannot be opened."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._fd: int | None = os.open(path, os.O_RDWR | os.O_CLOEXEC)
        except PermissionError:
            self._fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            pid = _holder(self._fd) if exc.errno in (errno.EWOULDBLOCK, errno.EACCES) else None
            os.close(self._fd)
            self._fd = None
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                raise LockedError(path, pid) from None
            raise

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)        # closing the only descriptor drops the flock
            self._fd = None
