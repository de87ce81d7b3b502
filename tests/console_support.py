"""Helpers for the console tests: `icpg serve` as a subprocess with its console, headless
Chromium driven by Playwright, and pixel statistics of a screenshot.

Nothing here is a stand-in: the service is the real one (uvicorn + controller + console on
loopback ports) and the browser is Debian's Chromium at /usr/bin/chromium.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import httpx
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "artifacts"
CHROMIUM = Path("/usr/bin/chromium")
#: Flags that let Debian's Chromium render viser's WebGL scene headless (notes/stack.md).
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--disable-gpu",
    "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
)
#: A browser test module's marks: `browser`, and skipped where Chromium is missing, except under
#: CI (set by .ci/run), where that is a failure
BROWSER_MARKS = (
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists() and not os.environ.get("CI"),
                       reason=f"{CHROMIUM} is not installed (apt-get install chromium)"),
)
#: The console logs this line with the port it really bound (web.console.Console.start).
CONSOLE_URL_LINE = re.compile(r"therapist console on (http://\S+/)")


def free_port() -> int:
    """A TCP port that was free on 127.0.0.1 a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def chromium_browser() -> Iterator[Any]:
    """Debian's Chromium through Playwright, headless, for a module's browser tests."""
    from playwright import sync_api

    with sync_api.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_FLAGS))
        try:
            yield chromium
        finally:
            chromium.close()


def signed_in_tab(browser: Any, url: str, name: str, token: str,
                  viewport: tuple[int, int] = (1150, 850)) -> Any:
    """A new tab of `browser` signed in to the console at `url` as `name` with `token`, its
    patient list shown and viser's software-WebGL notice closed."""
    from playwright import sync_api
    from web import words

    tab = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]}).new_page()
    tab.goto(url)
    tab.locator("#name").fill(name)
    tab.locator("#token").fill(token)
    tab.get_by_role("button", name="Sign in").click()
    tab.get_by_label(words.PATIENT_LABEL, exact=True).wait_for(timeout=30000)
    try:
        tab.locator(".mantine-Notification-closeButton").first.click(timeout=3000)
    except sync_api.TimeoutError:
        pass
    return tab


def wait_for(condition: Callable[[], Any], timeout: float, what: str, interval: float = 0.05) -> Any:
    """Poll `condition()` until it returns something truthy (returned) or `timeout` s pass."""
    deadline = time.monotonic() + timeout
    last: Any = None
    while True:
        last = condition()
        if last:
            return last
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not true after {timeout} s (last value {last!r})")
        time.sleep(interval)


class ConsoleService:
    """`python -m icpg.cli serve` with the console on, on free loopback ports.

    Args:
        workdir: folder for the history and the log.
        args: more `icpg serve` flags.
        token: ICPG_TOKEN of the service (sent by `post`/`put`), or None.

    Attributes (after `start()`): api_url ("http://127.0.0.1:PORT"), console_url (the page).
    """

    def __init__(self, workdir: Path, *args: str, token: str | None = None) -> None:
        self.workdir = workdir
        self.token = token
        self.api_port = free_port()
        self.api_url = f"http://127.0.0.1:{self.api_port}"
        self.console_url = ""
        self.log_path = workdir / "icpg-serve.log"
        self.args = ["--host", "127.0.0.1", "--port", str(self.api_port), "--console",
                     "--console-port", "0", "--history", str(workdir / "history.sqlite3"),
                     "--log-level", "info", *args]
        self.process: subprocess.Popen | None = None

    def log(self) -> str:
        """Everything the service wrote so far (stdout and stderr)."""
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def start(self, timeout: float = 90.0) -> "ConsoleService":
        env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        env.pop("ICPG_TOKEN", None)
        if self.token is not None:
            env["ICPG_TOKEN"] = self.token
        with open(self.log_path, "wb") as out:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "icpg.cli", "serve", *self.args], cwd=REPO, env=env,
                stdout=out, stderr=subprocess.STDOUT)
        try:
            self.console_url = wait_for(self._console_url, timeout, "console URL in the log")
            wait_for(self._healthy, timeout, f"{self.api_url}/api/health")
        except BaseException:
            self.stop()
            raise RuntimeError(f"icpg serve did not start; its output:\n{self.log()}") from None
        return self

    def _console_url(self) -> str | None:
        if self.process is not None and self.process.poll() is not None:
            raise RuntimeError(f"icpg serve exited with {self.process.returncode}:\n{self.log()}")
        match = CONSOLE_URL_LINE.search(self.log())
        return match.group(1) if match else None

    def _healthy(self) -> bool:
        try:
            return httpx.get(f"{self.api_url}/api/health", timeout=2.0).status_code == 200
        except httpx.HTTPError:
            return False

    def get(self, path: str) -> Any:
        """GET a JSON resource of the API (path like "/api/state"), raising on an error status."""
        response = httpx.get(f"{self.api_url}{path}", timeout=5.0, headers=self._headers(None))
        response.raise_for_status()
        return response.json()

    def state(self) -> dict[str, Any]:
        """GET /api/state."""
        return self.get("/api/state")

    def _headers(self, name: str | None) -> dict[str, str]:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        if name:
            headers["X-ICPG-Client"] = name
        return headers

    def post(self, path: str, body: dict[str, Any] | None = None, *,
             name: str | None = None) -> httpx.Response:
        """POST to the API (path like "/api/command"), with the token when the service has one
        and `name` as the caller's X-ICPG-Client."""
        return httpx.post(f"{self.api_url}{path}", json=body, timeout=5.0,
                          headers=self._headers(name))

    def put(self, path: str, body: dict[str, Any], *, name: str | None = None) -> httpx.Response:
        return httpx.put(f"{self.api_url}{path}", json=body, timeout=5.0,
                         headers=self._headers(name))

    def history(self, since_total: int = 0) -> tuple[int, list[dict[str, Any]]]:
        """(total, the events after the first `since_total`, oldest first) of GET /api/history."""
        total = int(self.get("/api/history?limit=1")["total"])
        new = total - since_total
        if new <= 0:
            return total, []
        items = self.get(f"/api/history?limit={min(new, 500)}")["items"]  # newest first
        return total, list(reversed(items))

    def login_cookie(self, name: str = "test") -> str:
        """`name=value` of a console session cookie, from GET /icpg/login with the token."""
        response = httpx.get(f"{self.console_url}icpg/login", timeout=5.0,
                             headers={"Authorization": f"Bearer {self.token}",
                                      "X-Icpg-Name": name})
        assert response.status_code == 204, response.text
        return response.headers["set-cookie"].split(";")[0]

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGTERM, then wait (kill after `timeout` s). Returns the exit status."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        return self.process.returncode


def png_to_gray(png: bytes) -> np.ndarray:
    """Decode PNG bytes into a grey-level image (H, W) with values in [0, 1]."""
    import matplotlib.image

    rgb = np.asarray(matplotlib.image.imread(io.BytesIO(png), format="png"), dtype=np.float64)
    if rgb.ndim == 2:
        return rgb
    return rgb[..., :3] @ np.array([0.299, 0.587, 0.114])


def png_to_rgb(png: bytes) -> np.ndarray:
    """Decode PNG bytes into an RGB image (H, W, 3) with values 0-255."""
    import matplotlib.image

    image = np.asarray(matplotlib.image.imread(io.BytesIO(png), format="png"), dtype=np.float64)
    return image[..., :3] * 255.0


def count_colour(png: bytes, rgb: tuple[int, int, int], tolerance: float = 40.0) -> int:
    """Number of pixels within `tolerance` (Euclidean, 0-255 scale) of the colour `rgb`."""
    distance = np.linalg.norm(png_to_rgb(png) - np.asarray(rgb, dtype=np.float64), axis=-1)
    return int(np.count_nonzero(distance < tolerance))


def pixel_std(png: bytes) -> float:
    """Standard deviation of the grey levels of a PNG screenshot (0 for a blank, uniform image)."""
    return float(png_to_gray(png).std())


def changed_fraction(png_a: bytes, png_b: bytes, threshold: float = 0.05) -> float:
    """Fraction of pixels whose grey level differs by more than `threshold` between two PNGs."""
    a, b = png_to_gray(png_a), png_to_gray(png_b)
    if a.shape != b.shape:
        raise ValueError(f"screenshots differ in size: {a.shape} vs {b.shape}")
    return float(np.mean(np.abs(a - b) > threshold))
