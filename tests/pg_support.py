"""A throwaway PostgreSQL cluster for the storage tests: `initdb` in a temporary folder, `pg_ctl`
on a free loopback port, run as an unprivileged user (PostgreSQL refuses to run as root: under
root the cluster belongs to the `postgres` user, else `nobody`), torn down by its postmaster's
pid. Binaries come from `pg_config --bindir` or /usr/lib/postgresql/*/bin (Debian's
`postgresql` package). Without them the tests skip, except under CI (CI set), where they fail.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from tests.server_support import free_port


def pg_bindir() -> Path | None:
    """The folder holding initdb and pg_ctl, or None."""
    candidates = []
    pg_config = shutil.which("pg_config")
    if pg_config:
        try:
            candidates.append(subprocess.run([pg_config, "--bindir"], capture_output=True,
                                             text=True, timeout=10).stdout.strip())
        except (OSError, subprocess.SubprocessError):
            pass
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
    for folder in candidates:
        if folder and (Path(folder) / "initdb").exists() and (Path(folder) / "pg_ctl").exists():
            return Path(folder)
    return None


def require_pg_bindir() -> Path:
    """pg_bindir(), or skip the test (fail under CI) when PostgreSQL is not installed."""
    bindir = pg_bindir()
    if bindir is None:
        message = ("PostgreSQL binaries (initdb, pg_ctl) not found: install Debian's `postgresql` "
                   "(pg_config --bindir or /usr/lib/postgresql/*/bin)")
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return bindir


class PostgresCluster:
    """initdb + pg_ctl in a temp folder; `url(db)` gives a postgresql+psycopg URL."""

    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.port = free_port()
        self.root = Path(tempfile.mkdtemp(prefix="icpg-pg-"))
        os.chmod(self.root, 0o755)
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self.user: str | None = None
        if os.geteuid() == 0:
            self.user = "postgres" if _has_user("postgres") else "nobody"
            entry = pwd.getpwnam(self.user)
            os.chown(self.root, entry.pw_uid, entry.pw_gid)
        self.pid: int | None = None

    def _run(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run([str(self.bindir / args[0]), *args[1:]], capture_output=True,
                              text=True, timeout=timeout, user=self.user, cwd=self.root,
                              env={**os.environ, "LC_ALL": "C.UTF-8", "TZ": "UTC"})

    def init(self) -> "PostgresCluster":
        done = self._run("initdb", "-D", str(self.data), "-U", "icpg", "--auth=trust",
                         "-E", "UTF8", "--no-sync", "--no-instructions")
        if done.returncode != 0:
            raise RuntimeError(f"initdb failed: {done.stdout}{done.stderr}")
        return self

    def start(self) -> "PostgresCluster":
        opts = (f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.root} "
                f"-c fsync=off -c full_page_writes=off -c max_connections=50")
        done = self._run("pg_ctl", "-D", str(self.data), "-l", str(self.log), "-o", opts,
                         "-w", "-t", "60", "start")
        if done.returncode != 0:
            log = self.log.read_text() if self.log.exists() else ""
            raise RuntimeError(f"pg_ctl start failed: {done.stdout}{done.stderr}\n{log}")
        self.pid = int((self.data / "postmaster.pid").read_text().split()[0])
        return self

    def stop_immediate(self) -> None:
        """`pg_ctl stop -m immediate`: the server dies without a checkpoint (like a crash)."""
        done = self._run("pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop")
        if done.returncode != 0:
            raise RuntimeError(f"pg_ctl stop failed: {done.stdout}{done.stderr}")
        self.pid = None

    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://icpg@127.0.0.1:{self.port}/{database}"

    def create_database(self, name: str) -> str:
        """CREATE DATABASE name; returns its URL."""
        import psycopg

        with psycopg.connect(host="127.0.0.1", port=self.port, user="icpg", dbname="postgres",
                             autocommit=True, connect_timeout=10) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def teardown(self) -> None:
        """Stop the postmaster by its pid (SIGQUIT, then SIGKILL) and delete the folder."""
        pid = self.pid
        if pid is None and (self.data / "postmaster.pid").exists():
            try:
                pid = int((self.data / "postmaster.pid").read_text().split()[0])
            except (OSError, ValueError, IndexError):
                pid = None
        if pid is not None:
            for sig, wait in ((signal.SIGQUIT, 10.0), (signal.SIGKILL, 5.0)):
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    break
                deadline = time.monotonic() + wait
                while time.monotonic() < deadline and _alive(pid):
                    time.sleep(0.05)
                if not _alive(pid):
                    break
        self.pid = None
        shutil.rmtree(self.root, ignore_errors=True)


def _has_user(name: str) -> bool:
    try:
        pwd.getpwnam(name)
    except KeyError:
        return False
    return True


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie child would count as alive; the postmaster is not our child (pg_ctl forks it)
    return True


@pytest.fixture(scope="session")
def pg_cluster():
    """One throwaway cluster for the session (skipped, or failed under CI, without PostgreSQL)."""
    cluster = PostgresCluster(require_pg_bindir()).init().start()
    try:
        yield cluster
    finally:
        cluster.teardown()
