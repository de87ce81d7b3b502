"""Fresh clone: the README's two commands work from nothing in a new directory.

Clones the repository (its committed HEAD) into a temp dir, then
1. `make test PYTEST_ARGS=tests/test_packaging.py` there: .venv is created from nothing, the
   project and its extras are installed, and pytest runs (one cheap module: the suite is not run
   inside itself);
2. `make serve ARGS='--port P --console-port Q ...'` there, until /api/health answers `ok` and
   the console page loads; then SIGTERM to its process group.
About 1-2 minutes (the .venv install from the local package mirror / pip cache is most of it);
marked `slow`. Under CI=true a missing git checkout is a failure, elsewhere a skip.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _clean_env() -> dict[str, str]:
    """Our environment without this checkout's virtualenv, so the clone builds its own."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    own_bin = str(REPO / ".venv" / "bin")
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p != own_bin)
    env.pop("PYTEST_ADDOPTS", None)
    return env


def _get(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=3) as response:
        return response.status, response.read()


def test_fresh_clone_make_test_then_make_serve(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if head.returncode != 0:
        message = f"{REPO} is not a git checkout with a commit: {head.stderr.strip()}"
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)
    clone = tmp_path / "icpg"
    subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(REPO), str(clone)], check=True)
    assert not (clone / ".venv").exists()
    env = _clean_env()
    timings: dict[str, float] = {}

    start = time.monotonic()
    proc = subprocess.run(["make", "test", "PYTEST_ARGS=-p no:cacheprovider tests/test_packaging.py"],
                          cwd=clone, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=1200)
    timings["make test (venv from nothing + tests/test_packaging.py)"] = time.monotonic() - start
    noise = "is neither a file nor a directory"   # this machine's pip mirror config
    output = "\n".join(line for line in proc.stdout.splitlines() if noise not in line)
    assert proc.returncode == 0, f"make test failed in the fresh clone:\n{output[-4000:]}"
    assert (clone / ".venv" / ".installed").exists() and (clone / ".venv" / "bin" / "icpg").exists()
    summary = [line for line in output.splitlines() if re.match(r"^=*\s*\d+ passed", line)]
    assert summary and "failed" not in summary[-1] and "error" not in summary[-1], output[-2000:]

    api_port, console_port = _free_port(), _free_port()
    args = (f"ARGS=--port {api_port} --console-port {console_port} "
            f"--history {tmp_path / 'history.sqlite3'}")
    log_path = tmp_path / "serve.log"
    start = time.monotonic()
    with open(log_path, "w") as log:
        server = subprocess.Popen(["make", "serve", args], cwd=clone, env=env, stdin=subprocess.DEVNULL,
                                  stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        health, last = None, "no answer"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and server.poll() is None:
            try:
                status, body = _get(f"http://127.0.0.1:{api_port}/api/health")
                if status == 200:
                    health = json.loads(body)
                    break
            except (urllib.error.URLError, OSError) as exc:
                last = repr(exc)
            time.sleep(0.5)
        timings["make serve until /api/health answers"] = time.monotonic() - start
        assert health is not None, (f"make serve did not answer /api/health ({last}); "
                                    f"log:\n{log_path.read_text()[-3000:]}")
        assert health["status"] == "ok", health
        status, page = _get(f"http://127.0.0.1:{console_port}/")
        assert status == 200 and b"<html" in page.lower()
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait(timeout=10)
    with capsys.disabled():
        print("\n[fresh clone] " + "; ".join(f"{k}: {v:.1f} s" for k, v in timings.items()))
