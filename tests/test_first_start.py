"""A first start with numba's cache empty (a fresh install): the loop is on time from its first
tick (the interpreted kernel while a background process compiles; `server.runtime.warmup`), and
the service then swaps to the compiled kernel without a fault.

No wall-clock bound is asserted: the service measures its own deadlines (the loop's timing window
in shared memory) and says in /api/health when more than ICPG_MAX_OVERRUN_SHARE of them were
missed; "the first 10 s" are counted on the loop's own clock (the frames' time). A still arm costs
the interpreted loop about what it costs the compiled one (5 us a step), so the neighbours on a
shared host move the figures as much as they move a warm start's: when the first 10 s miss the
limit, a warm start on the same host right after is the control, with a busy process beside it
in place of the background compile (which takes a core of its own), and the test is skipped when
that one misses it too (the host, not the code, is then what is measured).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from tests.server_support import REPO, free_port, wait_healthy

# with the installs (`make test-install`, one test at a time): a first start after a fresh
# install, measured without another test worker beside it (on 2 cores the interpreted loop beside
# the compile and a second worker missed 1.2-1.4 % of its deadlines where a warm one did not)
pytestmark = [pytest.mark.install, pytest.mark.slow, pytest.mark.timeout(900)]

FIRST_S = 10.0          # the first seconds of the loop's clock that must meet the health limit
SWAP_WAIT_S = 400.0     # how long the background compile may take on a busy host
SWAPPED = "the loop runs it from seq"


@dataclass
class Start:
    """An `icpg serve` on `cache`, its log, and what its health said in its first seconds."""

    cache: Path
    history: Path
    process: subprocess.Popen | None = None
    lines: list[str] = field(default_factory=list)
    missed: list[str] = field(default_factory=list)     # health's missed-deadline reasons

    def start(self) -> httpx.Client:
        port = free_port()
        env = {**os.environ, "NUMBA_CACHE_DIR": str(self.cache),
               "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        env.pop("ICPG_START_MOVING", None)        # the product's default: the arm starts still
        self.process = subprocess.Popen(
            [sys.executable, "-m", "icpg.cli", "serve", "--no-console", "--port", str(port),
             "--history", str(self.history)],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        threading.Thread(target=lambda: self.lines.extend(self.process.stdout),
                         daemon=True).start()
        wait_healthy(f"http://127.0.0.1:{port}", 120.0, self.process)
        return httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5.0)

    def first_seconds(self, client: httpx.Client) -> dict:
        """Health every 0.25 s until the loop's clock has run FIRST_S s; the last answer."""
        health = client.get("/api/health").json()
        t_first = health["time"]
        while True:
            assert health["loop_alive"], (health, self.log())
            other = [r for r in health["reasons"] if "of its deadlines" not in r]
            assert not other, (health, self.log())
            self.missed += [f"t={health['time'] - t_first:.1f} s: {r}" for r in health["reasons"]
                            if "of its deadlines" in r]
            if health["time"] >= t_first + FIRST_S:
                return health
            time.sleep(0.25)
            health = client.get("/api/health").json()

    def stop(self) -> int:
        assert self.process is not None
        self.process.terminate()
        try:
            return self.process.wait(30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()

    def log(self) -> str:
        return "".join(line for line in self.lines if "GET /api/health" not in line)


def test_a_fresh_numba_cache_still_gives_a_loop_on_time_from_its_first_tick(
        tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    cold = Start(cache, tmp_path / "cold.sqlite3")
    try:
        with cold.start() as client:
            health = cold.first_seconds(client)
            assert "interpreted kernel" in cold.log(), cold.log()
            assert health["station"] == "still"
            # the compile ends (later on a busy host); the loop takes the compiled kernel
            deadline = time.monotonic() + SWAP_WAIT_S
            while SWAPPED not in cold.log():
                assert cold.process.poll() is None, cold.log()
                assert time.monotonic() < deadline, cold.log()
                time.sleep(0.5)
            time.sleep(1.0)
            health = client.get("/api/health").json()
            assert health["loop_alive"] and health["faults"] == 0, health
            assert health["last_fault"] is None and health["station"] == "still", health
    finally:
        code = cold.stop()
    assert code == 0, cold.log()
    assert any(cache.rglob("*.nbi")), "the background compile left nothing in the cache"
    if not cold.missed:
        return
    control = Start(cache, tmp_path / "warm.sqlite3")          # now warm: compiled at once
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])   # as the compile did
    try:
        with control.start() as client:
            control.first_seconds(client)
    finally:
        busy.kill()
        busy.wait()
        control.stop()
    assert "loaded from numba's cache" in control.log(), control.log()
    if control.missed:
        pytest.skip(f"this host misses deadlines with a warm cache too ({control.missed}); "
                    f"cold: {cold.missed}")
    pytest.fail(f"a cold start missed deadlines where a warm one did not: {cold.missed}")
