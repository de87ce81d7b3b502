"""The history seen through `icpg serve` (real processes, real HTTP): one server per SQLite file,
another process's 8 s write lock plus kill -9 of the server with every acknowledged command
present afterwards, a read-only file, and PostgreSQL killed mid-burst. Commands are refused with
503 naming the database while it cannot be written, and health says `degraded`."""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from server.config import Settings
from server.storage import History
from tests.pg_support import pg_cluster  # noqa: F401 - the session fixture
from tests.server_support import REPO, ServerProcess, free_port
from tests.storage_support import child_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

MOTION = "horizontal_circle"


class Burst:
    """Commands posted one after another from a thread, each with its own period (10 s + i ms);
    `acked` holds the periods answered 200, `refused` the 503 messages."""

    def __init__(self, base_url: str) -> None:
        self.base_url = base_url
        self.acked: list[float] = []
        self.refused: list[str] = []
        self.other: list[tuple[int, str]] = []      # anything but 200 and 503
        self.health: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "Burst":
        self._thread.start()
        return self

    def _run(self) -> None:
        i = 0
        with httpx.Client(base_url=self.base_url, timeout=30.0) as client:
            while not self._stop.is_set():
                period = round(10.0 + i * 0.001, 3)
                i += 1
                try:
                    r = client.post("/api/command", json={"motion": MOTION, "period": period})
                except httpx.HTTPError:
                    time.sleep(0.05)          # the server is gone (killed): nothing was acked
                    continue
                if r.status_code == 200:
                    self.acked.append(period)
                elif r.status_code == 503:
                    self.refused.append(r.json().get("detail", r.text) if r.headers.get(
                        "content-type", "").startswith("application/json") else r.text)
                    time.sleep(0.05)
                else:
                    self.other.append((r.status_code, r.text[:300]))

    def sample_health(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                self.health.append(httpx.get(f"{self.base_url}/api/health", timeout=5).json())
            except httpx.HTTPError:
                pass
            time.sleep(0.5)

    def wait_acks(self, n: int, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.acked) < n and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(self.acked) >= n, f"only {len(self.acked)} commands acknowledged"

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(60)


def _stored_periods(**settings) -> set[float]:
    history = History.from_settings(Settings(console=False, history_retention_days=0, **settings))
    try:
        items = history.page(limit=100000, all_stations=True)["items"]
    finally:
        history.close()
    return {round(float(i["request"]["period"]), 3) for i in items
            if i["kind"] == "command" and i["accepted"] and isinstance(i["request"], dict)
            and i["request"].get("period") is not None}


_LOCKER = """
import sqlite3, sys, time
conn = sqlite3.connect(sys.argv[1], isolation_level=None)
conn.execute("BEGIN IMMEDIATE")
print("locked", flush=True)
time.sleep(8.0)
conn.execute("COMMIT")
print("released", flush=True)
"""


def _descendants(pid: int) -> list[int]:
    """Every living process below `pid` (children first found through /proc's parent links)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _kill_9_server(server: ServerProcess) -> None:
    """kill -9 of the whole server: the API process and what it started (the runtime, the
    shared-memory tracker), so none of them keeps the output pipe open."""
    below = _descendants(server.process.pid)
    server.process.send_signal(signal.SIGKILL)
    for pid in below:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    server.stop(signal.SIGKILL)


def _second_server(history: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "icpg.cli", "serve", "--port", str(free_port()),
                           "--no-console", "--history", str(history)], cwd=REPO, env=child_env(),
                          capture_output=True, text=True, timeout=180)


def test_one_server_per_file_and_a_write_lock_plus_kill_9_lose_no_acknowledged_command(tmp_path):
    path = tmp_path / "history.sqlite3"
    first = ServerProcess("--history", str(path), "--log-level", "warning",
                          env={"ICPG_STATION": "robot-1"}).start()
    try:
        second = _second_server(path)
        assert second.returncode == 2, second.stdout + second.stderr
        said = second.stdout + second.stderr
        assert str(path) in said and f"pid {first.process.pid}" in said, said
        burst = Burst(first.base_url).start()
        burst.wait_acks(10)
        health = threading.Thread(target=burst.sample_health, args=(9.0,), daemon=True)
        health.start()
        locker = subprocess.run([sys.executable, "-c", _LOCKER, str(path)], capture_output=True,
                                text=True, timeout=60)
        assert locker.stdout.split() == ["locked", "released"], locker.stderr
        health.join(15)
        burst.wait_acks(len(burst.acked) + 10)
        _kill_9_server(first)
        burst.stop()
    finally:
        if first.process.poll() is None:
            _kill_9_server(first)
    assert burst.refused, ("commands during the 8 s lock must be refused (busy timeout 5 s); "
                           f"other answers: {burst.other[:3]}")
    assert any(str(path) in str(m) for m in burst.refused), burst.refused[:3]
    degraded = [h for h in burst.health if h.get("status") == "degraded"
                and any(str(path) in r for r in h.get("reasons", []))]
    assert degraded, "health must say degraded, naming the file, while it cannot be written"
    missing = sorted(set(burst.acked) - _stored_periods(history_path=path))
    assert not missing, f"acknowledged but not stored: {missing[:10]} of {len(burst.acked)}"


def test_read_only_file_refuses_commands_with_503_naming_it(tmp_path):
    if shutil.which("chattr") is None:
        pytest.skip("chattr not installed (the test makes the file immutable, which binds root too)")
    path = tmp_path / "history.sqlite3"
    History.from_settings(Settings(console=False, history_path=path)).close()
    done = subprocess.run(["chattr", "+i", str(path)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"this filesystem has no immutable flag: {done.stderr.strip()}")
    try:
        server = ServerProcess("--history", str(path)).start()
        try:
            health = httpx.get(f"{server.base_url}/api/health", timeout=10).json()
            assert health["status"] == "degraded"
            assert any(str(path) in r for r in health["reasons"]), health["reasons"]
            r = httpx.post(f"{server.base_url}/api/command", json={"motion": MOTION, "period": 9.0},
                           timeout=30)
            assert r.status_code == 503 and str(path) in r.text, r.text
        finally:
            server.stop()
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


def test_postgresql_killed_mid_burst_refuses_then_recovers_losing_nothing(pg_cluster):
    url = pg_cluster.create_database("service_burst")
    server = ServerProcess("--log-level", "warning",
                           env={"ICPG_DATABASE_URL": url, "ICPG_STATION": "clinic-robot",
                                "ICPG_STORAGE_TIMEOUT_S": "2"}).start()
    burst = Burst(server.base_url).start()
    try:
        burst.wait_acks(10)
        pg_cluster.stop_immediate()
        deadline = time.monotonic() + 60
        while not burst.refused and time.monotonic() < deadline:
            time.sleep(0.05)
        assert burst.refused, "commands while PostgreSQL is down must be refused with 503"
        assert "service_burst" in str(burst.refused[0]), burst.refused[0]
        health = httpx.get(f"{server.base_url}/api/health", timeout=10).json()
        assert health["status"] == "degraded", health
        down = len(burst.acked)
        pg_cluster.start()
        burst.wait_acks(down + 10)
        # a failed probe is cleared only by the next probe (once a second while failing, so a
        # full disk whose reused WAL still takes records does not flip the status): health
        # follows the recovered writes within a few probe intervals
        deadline = time.monotonic() + 10
        while True:
            reasons = httpx.get(f"{server.base_url}/api/health", timeout=10).json()["reasons"]
            if not any("history" in r for r in reasons) or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert not any("history" in r for r in reasons), reasons
    finally:
        burst.stop()
        if pg_cluster.pid is None:
            pg_cluster.start()
        server.stop()
    missing = sorted(set(burst.acked) - _stored_periods(database_url=url))
    assert not missing, f"acknowledged but not stored: {missing[:10]} of {len(burst.acked)}"


def test_a_flood_of_unauthenticated_requests_adds_a_bounded_number_of_rows(tmp_path):
    path = tmp_path / "history.sqlite3"
    # warning: an access-log line per request would fill the undrained stdout pipe
    server = ServerProcess("--history", str(path), "--log-level", "warning",
                           env={"ICPG_TOKEN": "s3cret-token"}).start()
    n = 0
    try:
        with httpx.Client(base_url=server.base_url, timeout=30.0) as client:
            started = time.monotonic()
            while time.monotonic() - started < 10.0 and n < 5000:
                sent = time.monotonic()
                try:
                    r = client.post("/api/hold", headers={"Authorization": "Bearer wrong"})
                except httpx.HTTPError as exc:
                    raise AssertionError(f"request {n} failed after {time.monotonic() - sent:.1f} s "
                                         f"({time.monotonic() - started:.1f} s in): {exc!r}") from None
                assert r.status_code == 401, r.text
                n += 1
    finally:
        server.stop()
    assert n >= 200, f"only {n} requests in 10 s"
    conn = sqlite3.connect(path)
    try:
        stored = conn.execute("SELECT count(*) FROM events WHERE status_code = 401").fetchone()[0]
        counted, windows = conn.execute(
            "SELECT coalesce(sum(count), 0), count(*) FROM refusal_windows "
            "WHERE status_code = 401").fetchone()
    finally:
        conn.close()
    assert windows <= 2 and stored <= 5 * windows, (stored, windows)     # 10 s touch <= 2 minutes
    assert counted == n, f"{n} refusals answered, {counted} counted"
