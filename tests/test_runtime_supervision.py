"""Supervision across real processes: `icpg serve` as a subprocess, its runtime process killed
with SIGKILL while stream clients are connected; shared memory gone after SIGTERM, SIGINT and
a crash of the API process itself."""

from __future__ import annotations

import asyncio
import json
import os
import select
import signal
import time

import httpx
import numpy as np
import psutil
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from tests.server_support import ServerProcess

# each test starts `icpg serve` processes and kills them: CI runs these, `make test-fast` does not
pytestmark = pytest.mark.slow


def shm_path(health: dict) -> str:
    return "/dev/shm/" + health["runtime"]["shared_memory"].lstrip("/")


def wait_for(predicate, timeout: float, what: str, interval: float = 0.005):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"{what}: not within {timeout} s")


@pytest.fixture
def serve(tmp_path):
    servers = []

    def start(*args: str) -> ServerProcess:
        srv = ServerProcess("--history", str(tmp_path / f"h{len(servers)}.sqlite3"), *args).start()
        servers.append(srv)
        return srv

    yield start
    for srv in servers:
        if srv.process.poll() is None:
            srv.stop()


async def _stream_until_closed(url: str, clients: int, seconds: float) -> list[dict]:
    """`clients` streams; for each: the statuses seen, the close code, frames received."""
    async def one() -> dict:
        seen: list[str] = []
        async with connect(url, ping_interval=None) as ws:
            try:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    frame = json.loads(await asyncio.wait_for(ws.recv(), 5))
                    seen.append(frame["status"])
            except ConnectionClosed as closed:
                return {"statuses": seen, "code": closed.rcvd.code if closed.rcvd else None}
        return {"statuses": seen, "code": None}

    return await asyncio.gather(*(one() for _ in range(clients)))


def test_kill_9_of_the_runtime_degrades_at_once_then_a_fresh_runtime_holds_the_posture(serve):
    srv = serve()
    api = srv.base_url
    health = httpx.get(f"{api}/api/health").json()
    pid = health["runtime"]["pid"]
    assert health["runtime"]["alive"] and pid != srv.process.pid
    assert httpx.post(f"{api}/api/command", json={"motion": "vertical_circle", "period": 7.0}).status_code == 200
    time.sleep(1.0)
    before = httpx.get(f"{api}/api/state").json()

    async def scenario():
        streams = asyncio.create_task(_stream_until_closed(
            f"{srv.ws_url}/ws/reference?rate=100", 5, 30.0))
        await asyncio.sleep(0.5)
        # a peer in this process notices the death the way the API's watchdog does (a process
        # handle that becomes readable): how long the host itself took to tell anyone
        pidfd = os.pidfd_open(pid)
        killed_at = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        select.select([pidfd], [], [], 10.0)
        seen_at = time.monotonic()
        os.close(pidfd)
        async with httpx.AsyncClient() as client:
            while True:
                h = (await client.get(f"{api}/api/health")).json()
                if h["status"] == "degraded" and not h["runtime"]["alive"]:
                    # the API's monotonic clock is this one: when it noticed, after the kill
                    degraded_after = h["runtime"]["died_at"] - killed_at
                    break
                await asyncio.sleep(0.005)
            refused = await client.post(f"{api}/api/hold")
        return degraded_after, seen_at - killed_at, refused, await streams

    degraded_after, peer_after, refused, streams = asyncio.run(scenario())
    # at once: within 100 ms of the moment the host let a watcher know (on a quiet host the
    # peer sees it within a millisecond)
    assert 0 <= degraded_after < peer_after + 0.1, \
        f"degraded after {degraded_after * 1e3:.0f} ms (a peer saw it after {peer_after * 1e3:.0f} ms)"
    assert refused.status_code == 503 and "runtime" in refused.json()["detail"]
    for stream in streams:                           # every stream: told, then closed
        assert stream["code"] == 1012 and stream["statuses"][-1] == "dead"
        assert "ok" in stream["statuses"]
    # the API stays up, a fresh runtime starts and holds where the old one was
    health = wait_for(lambda: (h := httpx.get(f"{api}/api/health").json())["runtime"]["alive"] and h,
                      60, "a new runtime")
    assert health["runtime"]["pid"] != pid and health["runtime"]["generation"] == 1
    state = httpx.get(f"{api}/api/state").json()
    assert state["held"] and state["motion"] == "hold"
    assert state["resume_motion"] == "vertical_circle"
    assert np.abs(np.array(state["q"]) - np.array(before["q"])).max() < 0.5
    time.sleep(1.0)
    later = httpx.get(f"{api}/api/state").json()
    assert later["held"]                                 # never resumes by itself
    assert np.abs(np.array(later["dq"])).max() < 0.05
    kinds = [e["kind"] for e in httpx.get(f"{api}/api/history?limit=20").json()["items"]]
    assert "runtime_died" in kinds
    # and it takes commands again
    assert httpx.post(f"{api}/api/resume").status_code == 200
    assert httpx.get(f"{api}/api/state").json()["motion"] == "vertical_circle"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_no_shared_memory_is_left_after_a_signal(serve, sig):
    srv = serve()
    health = httpx.get(f"{srv.base_url}/api/health").json()
    path, runtime_pid = shm_path(health), health["runtime"]["pid"]
    assert os.path.exists(path)
    assert srv.stop(sig) == 0
    assert not os.path.exists(path)
    assert not psutil.pid_exists(runtime_pid) or \
        psutil.Process(runtime_pid).status() == psutil.STATUS_ZOMBIE


def test_no_shared_memory_and_no_runtime_are_left_after_the_api_process_crashes(serve):
    srv = serve()
    health = httpx.get(f"{srv.base_url}/api/health").json()
    path, runtime_pid = shm_path(health), health["runtime"]["pid"]
    srv.process.kill()                                   # the API process dies at once
    srv.process.wait(10)
    # the runtime notices its parent is gone and exits; the segment is unlinked for it
    wait_for(lambda: not psutil.pid_exists(runtime_pid), 10, "the runtime exits", 0.05)
    wait_for(lambda: not os.path.exists(path), 10, "the segment is unlinked", 0.05)
