"""Helpers for the service tests: a real uvicorn server on a free loopback port, in a thread
(fast: one process, numba compiled once) or as an `icpg serve` subprocess (signals, restarts)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_healthy(base_url: str, timeout: float = 60.0, process: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    last: Exception | None = None
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            raise RuntimeError(f"server exited with {process.returncode} before it was ready")
        try:
            if httpx.get(f"{base_url}/api/health", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError as exc:
            last = exc
        time.sleep(0.1)
    raise TimeoutError(f"{base_url} not healthy after {timeout} s: {last!r}")


class ServerThread:
    """Controller + FastAPI app under uvicorn.Server in a background thread."""

    def __init__(self, **settings: Any) -> None:
        from server.config import Settings

        settings.setdefault("port", free_port())
        settings.setdefault("console", False)
        self.settings = Settings(**settings)
        self.base_url = f"http://127.0.0.1:{self.settings.port}"
        self.ws_url = f"ws://127.0.0.1:{self.settings.port}"
        self.controller = None
        self._server = None
        self._thread: threading.Thread | None = None

    def start(self) -> "ServerThread":
        from server.app import create_app, make_server
        from server.controller import Controller
        from server.therapy.service import TherapyService

        self.controller = Controller(self.settings)
        self.controller.start()
        app = create_app(self.controller, TherapyService(self.controller))
        self._server, self._sock = make_server(app, self.settings, log_level="warning")
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self._sock]},
                                        name="uvicorn", daemon=True)
        self._thread.start()
        wait_healthy(self.base_url, 30.0)
        return self

    def __enter__(self) -> "ServerThread":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(10.0)
            self._sock.close()
        if self.controller is not None:
            self.controller.stop()


class ServerProcess:
    """`python -m icpg.cli serve ...` as a subprocess on a free port."""

    def __init__(self, *args: str, env: dict[str, str] | None = None, port: int | None = None,
                 nice: int = 0, unset: tuple[str, ...] = ()) -> None:
        self.nice = nice          # added to the process's niceness (negative: more CPU share)
        self.port = port or free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}"
        self.args = ["--port", str(self.port), "--no-console", *args]
        self.env = {**os.environ, **(env or {})}
        self.env["PYTHONPATH"] = str(REPO) + os.pathsep + self.env.get("PYTHONPATH", "")
        for name in unset:              # e.g. ICPG_START_MOVING: the product's default, still
            self.env.pop(name, None)
        self.process: subprocess.Popen | None = None
        self.output = ""

    def start(self, timeout: float = 90.0) -> "ServerProcess":
        self.process = subprocess.Popen(
            [sys.executable, "-m", "icpg.cli", "serve", *self.args], cwd=REPO, env=self.env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=(lambda: os.nice(self.nice)) if self.nice else None)
        try:
            wait_healthy(self.base_url, timeout, self.process)
        except Exception:
            self.stop()
            raise RuntimeError(f"server did not start; output:\n{self.output}") from None
        return self

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20.0) -> int:
        assert self.process is not None
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            out, _ = self.process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, _ = self.process.communicate()
        self.output += out or ""
        return self.process.returncode


def assert_healthy_but_for_the_host(health: dict) -> None:
    """The service is sound: `ok`, or `degraded` only because the loop missed deadlines. On a
    shared test host the deadline share depends on the neighbours, not on the code under test
    (bench/bench_load.py measures it on a quiet machine); every other reason fails."""
    assert health["loop_alive"], health
    if health["status"] == "ok":
        assert health["reasons"] == [], health
        return
    assert health["status"] == "degraded", health
    assert health["reasons"] and all("of its deadlines" in r for r in health["reasons"]), health
