"""`icpg serve` as a real subprocess: flags and environment, graceful SIGTERM/SIGINT, history
that survives a restart, and the console started beside the API."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import httpx
import pytest

from tests.server_support import REPO, ServerProcess, assert_healthy_but_for_the_host, free_port


def port_is_free(port: int) -> bool:
    """A server could listen on `port` now (TIME_WAIT left by closed connections is fine)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_history_survives_a_graceful_restart(tmp_path, sig):
    history = tmp_path / "session.sqlite3"
    first = ServerProcess("--history", str(history)).start()
    motions = [m for m in httpx.get(f"{first.base_url}/api/motions").json() if m["kind"] == "periodic"]
    name = motions[-1]["name"]
    with httpx.Client(base_url=first.base_url, headers={"X-ICPG-Client": "before-restart"}) as http:
        assert http.post("/api/command", json={"motion": name, "period": 11.0}).status_code == 200
        assert http.post("/api/command", json={"motion": "nonexistent"}).status_code == 422
    assert first.stop(sig) == 0, first.output
    assert port_is_free(first.port)
    assert "history closed" in first.output

    second = ServerProcess("--history", str(history), port=first.port).start()
    try:
        items = httpx.get(f"{second.base_url}/api/history", params={"limit": 100}).json()["items"]
    finally:
        assert second.stop() == 0
    kinds = [(i["kind"], i["accepted"]) for i in items]
    # newest first: start (2nd run), stop, refusal, command, start (1st run)
    assert kinds[:5] == [("start", True), ("stop", True), ("command", False), ("command", True),
                         ("start", True)]
    accepted = items[3]
    assert accepted["client"].endswith("(before-restart)")
    assert accepted["new"]["motion"] == name and accepted["new"]["period"] == 11.0
    assert "unknown motion" in items[2]["message"]


@pytest.mark.slow
def test_flags_beat_environment_which_beats_defaults(tmp_path):
    env = {"ICPG_LOOP_RATE": "500", "ICPG_HISTORY_PATH": str(tmp_path / "h.sqlite3"),
           "ICPG_GAMMA": "0"}
    srv = ServerProcess(env=env).start()
    try:
        robot = httpx.get(f"{srv.base_url}/api/robot").json()
        state = httpx.get(f"{srv.base_url}/api/state").json()
    finally:
        srv.stop()
    assert robot["loop_rate"] == 500.0 and robot["dt"] == pytest.approx(0.002)
    assert state["gamma"] == 0.0 and state["mode"] == "AS"

    srv = ServerProcess("--rate", "250", "--gamma", "2.5", env=env).start()
    try:
        robot = httpx.get(f"{srv.base_url}/api/robot").json()
        state = httpx.get(f"{srv.base_url}/api/state").json()
    finally:
        srv.stop()
    assert robot["loop_rate"] == 250.0 and state["gamma"] == 2.5


@pytest.mark.parametrize("args, message", [
    (["--rate", "fast"], "--rate"), (["--rate", "5"], "--rate"),
    (["--start-moving", "no_such_motion"], "valid motions"), (["--period", "nan"], "--period")])
def test_bad_settings_exit_2_with_one_clear_line(tmp_path, args, message):
    env = {**os.environ, "PYTHONPATH": str(REPO), "ICPG_HISTORY_PATH": str(tmp_path / "h.sqlite3")}
    proc = subprocess.run([sys.executable, "-m", "icpg.cli", "serve", "--no-console",
                           "--port", str(free_port()), *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_a_busy_port_is_a_clear_error(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        env = {**os.environ, "PYTHONPATH": str(REPO), "ICPG_HISTORY_PATH": str(tmp_path / "h.sqlite3")}
        proc = subprocess.run([sys.executable, "-m", "icpg.cli", "serve", "--no-console",
                               "--port", str(port)], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=120)
    assert proc.returncode == 2
    assert f"cannot listen on 127.0.0.1:{port}" in proc.stderr


@pytest.mark.slow
def test_the_console_starts_beside_the_api_and_stops_with_it(tmp_path):
    console_port = free_port()
    srv = ServerProcess("--history", str(tmp_path / "h.sqlite3"), "--console",
                        "--console-port", str(console_port))
    srv.start()
    try:
        health = httpx.get(f"{srv.base_url}/api/health").json()
        assert_healthy_but_for_the_host(health)
        console_up = httpx.get(f"http://127.0.0.1:{console_port}/", timeout=10).status_code == 200
    finally:
        rc = srv.stop()
    assert rc == 0, srv.output
    try:
        import web.console  # noqa: F401
    except ImportError:
        assert "console not started" in srv.output
    else:
        assert console_up
        assert port_is_free(console_port)


@pytest.mark.slow
def test_sigterm_with_open_stream_clients_still_exits_cleanly(tmp_path):
    import time

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    srv = ServerProcess("--history", str(tmp_path / "h.sqlite3")).start()
    clients = [connect(f"{srv.ws_url}/ws/reference?rate=100") for _ in range(3)]
    for ws in clients:
        ws.recv(timeout=5)
    started = time.monotonic()
    rc = srv.stop(signal.SIGTERM)
    took = time.monotonic() - started
    assert rc == 0, srv.output
    assert took < 15
    for ws in clients:
        with pytest.raises(ConnectionClosed):
            while True:
                ws.recv(timeout=5)
        ws.close()
    assert port_is_free(srv.port)
