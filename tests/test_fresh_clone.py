"""Fresh clone and fresh install: the README's commands work from nothing in a new directory.

Both tests work in one clone of the repository's committed HEAD (a module fixture), in this
order:

`test_pip_install_in_a_fresh_venv_shows_the_robot` is what a new user does: `python3 -m venv
.venv` in the clone, `pip install .` (not editable, dependencies from the package index pip is
configured for), then `icpg serve` from that venv in an empty folder, and headless Chromium
shows the console with the robot drawn (screenshots in artifacts/fresh-venv-*.png).

`test_fresh_clone_make_test_then_make_serve` then runs, in the same clone,
1. `make test PYTEST_ARGS=tests/test_packaging.py`: the Makefile's own install step (`pip
   install -e '.[test,bench]'`) on the venv the user's `pip install .` made -- or on a venv it
   creates from nothing when the first test did not run -- then pytest (one cheap module: the
   suite is not run inside itself). Sharing the venv saves a second install of every dependency
   (about a minute); `make test` from nothing is what CI itself runs on its clean clone;
2. `make serve ARGS='--port P --console-port Q ...'` there, until /api/health answers `ok` and
   the console page loads; then SIGTERM to its process group.

About 1-2 minutes each (the installs from the local package mirror / pip cache are most of it);
marked `slow` (the first also `browser`). Under CI=true a missing git checkout or Chromium is a
failure, elsewhere a skip.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tests.server_support import assert_healthy_but_for_the_host

REPO = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.install, pytest.mark.slow, pytest.mark.timeout(1500)]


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


def _clone_head(dest: Path) -> Path:
    """`git clone` of this checkout's HEAD into DEST (skip, or fail under CI, without one)."""
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if head.returncode != 0:
        message = f"{REPO} is not a git checkout with a commit: {head.stderr.strip()}"
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)
    subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(REPO), str(dest)], check=True)
    return dest


@pytest.fixture(scope="module")
def fresh_clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One clone of HEAD for both tests of the module (the venv made in it is shared)."""
    return _clone_head(tmp_path_factory.mktemp("fresh") / "icpg")


def _serving(health: dict) -> bool:
    """The loop runs and, where /api/health reports the console, the console runs too."""
    console = health.get("console")
    return bool(health.get("loop_alive")) and (not isinstance(console, dict) or bool(console.get("running")))


def _wait_for_health(url: str, process: subprocess.Popen, log_path: Path, timeout: float) -> dict:
    """Poll URL until it answers 200 with the loop (and console) running; fail with the log."""
    last = "no answer"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        try:
            status, body = _get(url)
            if status == 200 and _serving(json.loads(body)):
                return json.loads(body)
            last = f"HTTP {status}: {body[:300]!r}"
        except (urllib.error.URLError, OSError) as exc:
            last = repr(exc)
        time.sleep(0.5)
    pytest.fail(f"{url} did not report a running loop ({last}; exit {process.poll()}); "
                f"log:\n{log_path.read_text()[-3000:]}")


def largest_grey_region(png: bytes) -> float:
    """Share of the image covered by its largest connected region of light, unsaturated grey
    (grey level 150-235 of 255, channels within 12): the robot's shaded links. The floor grid's
    lines and the labels are thin, so their regions stay small."""
    from scipy import ndimage

    from tests.console_support import png_to_rgb

    rgb = png_to_rgb(png)
    grey = rgb.mean(axis=-1)
    mask = (grey > 150) & (grey < 235) & (rgb.max(axis=-1) - rgb.min(axis=-1) < 12)
    labels, count = ndimage.label(mask)
    if count == 0:
        return 0.0
    return float(np.bincount(labels.ravel())[1:].max() / mask.size)


def _stop_group(process: subprocess.Popen) -> None:
    """SIGTERM to the process group started with start_new_session=True, SIGKILL if it lingers."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


@pytest.mark.browser
def test_pip_install_in_a_fresh_venv_shows_the_robot(fresh_clone: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    from tests.console_support import ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, pixel_std

    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the browser tests, but {CHROMIUM} is missing")
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    from playwright import sync_api as playwright_sync

    source = fresh_clone
    env = _clean_env()
    # numba's cache files would otherwise go into site-packages/cpg/__pycache__, which pip's
    # uninstall leaves behind when the next test's `pip install -e` replaces this install: an
    # empty cpg/ folder in site-packages then shadows the editable package
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    python3 = shutil.which("python3", path=env["PATH"])
    assert python3, "no python3 on PATH"
    venv = source / ".venv"             # where `make` looks for it: the next test reuses it
    timings: dict[str, float] = {}
    start = time.monotonic()
    subprocess.run([python3, "-m", "venv", str(venv)], check=True, env=env, timeout=120)
    proc = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet",
                           "--disable-pip-version-check", str(source)],
                          cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=1200)
    timings["python3 -m venv + pip install . (not editable)"] = time.monotonic() - start
    noise = "is neither a file nor a directory"   # this machine's pip mirror config
    output = "\n".join(line for line in proc.stdout.splitlines() if noise not in line)
    assert proc.returncode == 0, f"pip install . failed:\n{output[-4000:]}"

    # the installed copy is what runs (not the copied or this checkout's sources), and it has no
    # hidden dependency: yourdfpy (the old robot view's) is not there
    empty = tmp_path / "elsewhere"
    empty.mkdir()
    where = subprocess.run([str(venv / "bin" / "python"), "-c",
                            "import importlib.util, web.robot_view; print(web.robot_view.__file__); "
                            "print(importlib.util.find_spec('yourdfpy'))"],
                           cwd=empty, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, timeout=120)
    assert where.returncode == 0, where.stdout
    module_file, yourdfpy = where.stdout.split()[-2:]
    assert Path(module_file).is_relative_to(venv), module_file
    assert yourdfpy == "None"

    api_port, console_port = _free_port(), _free_port()
    log_path = tmp_path / "serve.log"
    start = time.monotonic()
    with open(log_path, "w") as log:
        server = subprocess.Popen(
            [str(venv / "bin" / "icpg"), "serve", "--port", str(api_port), "--console-port",
             str(console_port), "--history", str(tmp_path / "history.sqlite3")],
            cwd=empty, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True)
    try:
        health = _wait_for_health(f"http://127.0.0.1:{api_port}/api/health", server, log_path, 240)
        timings["icpg serve until /api/health reports the loop"] = time.monotonic() - start
        ARTIFACTS.mkdir(exist_ok=True)
        with playwright_sync.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_FLAGS))
            try:
                page = browser.new_page(viewport={"width": 1200, "height": 800})
                page.goto(f"http://127.0.0.1:{console_port}/")
                canvas = page.locator("canvas").first
                canvas.wait_for(state="visible", timeout=30000)
                # the meshes (about 1 MB) and a few postures reach the page, then it is drawn
                time.sleep(6)
                page.screenshot(path=str(ARTIFACTS / "fresh-venv-console.png"))
                canvases = page.locator("canvas")
                areas = [(b["width"] * b["height"]) if (b := canvases.nth(i).bounding_box()) else 0
                         for i in range(canvases.count())]
                scene = canvases.nth(areas.index(max(areas)))
                shot = scene.screenshot()
                (ARTIFACTS / "fresh-venv-canvas.png").write_bytes(shot)
            finally:
                browser.close()
        spread, robot = pixel_std(shot), largest_grey_region(shot)
        with capsys.disabled():
            print(f"\n[fresh venv] canvas grey-level std {spread:.3f}, largest grey region "
                  f"{robot:.1%} of the canvas; " + "; ".join(f"{k}: {v:.1f} s" for k, v in timings.items()))
        assert spread > 0.03, f"the scene canvas looks blank (grey-level std {spread:.4f})"
        assert robot > 0.02, f"no robot-sized grey body on the canvas ({robot:.2%} of it)"
    finally:
        _stop_group(server)


def test_fresh_clone_make_test_then_make_serve(fresh_clone: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    clone = fresh_clone
    assert not (clone / ".venv" / ".installed").exists()   # make's install step has not run
    shared = (clone / ".venv" / "bin" / "python").exists()
    env = _clean_env()
    timings: dict[str, float] = {}

    start = time.monotonic()
    proc = subprocess.run(["make", "test", "PYTEST_ARGS=-p no:cacheprovider tests/test_packaging.py"],
                          cwd=clone, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=1200)
    timings["make test (" + ("on the venv of pip install ." if shared else "venv from nothing")
            + " + tests/test_packaging.py)"] = time.monotonic() - start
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
        assert_healthy_but_for_the_host(health)
        status, page = _get(f"http://127.0.0.1:{console_port}/")
        assert status == 200 and b"<html" in page.lower()
    finally:
        _stop_group(server)
    with capsys.disabled():
        print("\n[fresh clone] " + "; ".join(f"{k}: {v:.1f} s" for k, v in timings.items()))
