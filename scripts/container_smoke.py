#!/usr/bin/env python3
"""Build the icpg image with podman, run it, and check it from the host; then remove it all.

    .venv/bin/python scripts/container_smoke.py            # what tests/test_container.py runs
    .venv/bin/python scripts/container_smoke.py --compare-cold   # and a container without the cache

Steps (each timed in the output):
1. a private podman store in a temp dir (podman_sandbox.py, which explains its settings);
2. the base image: a LOCAL STAND-IN for python:3.11-slim made with debootstrap
   (container_images.py; cached between runs as an archive);
3. a wheelhouse of the image's dependencies (build_wheelhouse.py; cached, re-checked by pip);
4. `podman build --pull=never --build-arg WHEELHOUSE=wheelhouse` of the project's Dockerfile,
   from a build context holding the repo's files (tracked and untracked-not-ignored) and the
   wheelhouse, as an air-gapped build would;
5. the image's metadata: non-root user, ports 8000 and 8080 exposed, HEALTHCHECK on /api/health,
   CMD `icpg serve --host 0.0.0.0 --console-host 0.0.0.0`, numba's cache compiled into the image;
   the image's size is reported;
6. `podman run` of the image's own CMD (host network, as the notes require, so the API and
   console ports are set with ICPG_PORT / ICPG_CONSOLE_PORT to free ones), then from the host:
   GET /api/health, which must report a running loop within SERVE_WITHIN_S of `podman run`
   (the kernel is not compiled at start: its cache is in the image), one websocket frame from
   /ws/reference, the console page; the container's own HEALTHCHECK (`podman healthcheck run`),
   and the uid the service runs as;
7. every container and image removed by id, the temp dir deleted, checked.

Exit status 0 when every check passed; the last line says so and names the base as a stand-in.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import build_wheelhouse  # noqa: E402
from container_images import (STANDIN_TAG, default_cache_dir,  # noqa: E402
                              ensure_python_standin)
from podman_sandbox import PodmanSandbox, podman_missing  # noqa: E402

REPO = HERE.parent
IMAGE_TAG = "localhost/icpg:smoke"
STARTUP_TIMEOUT_S = 120.0   # how long to wait at all (to report how late a slow start was)
SERVE_WITHIN_S = 10.0       # a new container must serve (loop running) this soon after `podman run`
IMAGE_CMD = ["icpg", "serve", "--host", "0.0.0.0", "--console-host", "0.0.0.0"]


@dataclass
class SmokeReport:
    """What the smoke run saw; `lines` is the human-readable log, in order."""

    lines: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    health: dict | None = None
    frame: dict | None = None
    console_bytes: int = 0
    image_bytes: int = 0
    serve_after_s: float | None = None   # from `podman run` to /api/health with the loop running
    cold_serve_after_s: float | None = None   # the same with an empty numba cache (--compare-cold)
    base_is_standin: bool = False
    cleanup_problems: list[str] = field(default_factory=list)
    sandbox_root: Path | None = None

    def log(self, text: str) -> None:
        self.lines.append(text)
        print(text, flush=True)


def missing_tools() -> str | None:
    """Why the smoke test cannot run here (one line), or None."""
    reason = podman_missing()
    if reason:
        return reason
    if shutil.which("debootstrap") is None:
        return "debootstrap is not installed (apt-get install podman runc debootstrap)"
    return None


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wheelhouse_dir(cache_dir: Path) -> Path:
    """The cached wheelhouse for the current requirement lists (one folder per distinct list)."""
    key = hashlib.sha256("\n".join(build_wheelhouse.requirements(REPO)).encode()).hexdigest()[:16]
    for stale in cache_dir.glob("wheelhouse-*"):
        if stale.name != f"wheelhouse-{key}":
            shutil.rmtree(stale, ignore_errors=True)
    return cache_dir / f"wheelhouse-{key}"


def assemble_context(dest: Path, wheelhouse: Path) -> int:
    """Copy the repo's files (git: tracked + untracked-not-ignored) into DEST and hard-link the
    wheelhouse to DEST/wheelhouse; returns the number of source files."""
    listed = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard"], check=True, stdout=subprocess.PIPE).stdout
    count = 0
    for rel in sorted(set(filter(None, listed.decode().split("\0")))):
        src = REPO / rel
        if not src.is_file():   # deleted in the work tree but still in the index
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)
        count += 1
    def link_or_copy(src: str, dst: str) -> None:
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)

    shutil.copytree(wheelhouse, dest / "wheelhouse", copy_function=link_or_copy)
    return count


def http_get(url: str, timeout: float = 5.0) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=timeout) as response:
        return response.status, response.read()


def wait_for_health(url: str, deadline: float, container_alive) -> dict:
    """Poll URL until it answers 200 with JSON whose loop runs (`loop_alive`); raise with the
    last answer or error after DEADLINE."""
    last = "no answer yet"
    while time.monotonic() < deadline:
        if not container_alive():
            raise RuntimeError(f"the container exited before {url} answered")
        try:
            status, body = http_get(url, timeout=3)
            if status == 200 and json.loads(body).get("loop_alive"):
                return json.loads(body)
            last = f"HTTP {status}: {body[:300]!r}"
        except (urllib.error.URLError, ConnectionError, TimeoutError, OSError) as exc:
            last = repr(exc)
        time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer within {STARTUP_TIMEOUT_S:.0f} s: {last}")


def one_websocket_frame(url: str, timeout: float = 15.0) -> dict:
    from websockets.sync.client import connect

    with connect(url, open_timeout=timeout, close_timeout=2) as ws:
        return json.loads(ws.recv(timeout=timeout))


def check_image_config(pm: PodmanSandbox, report: SmokeReport) -> None:
    inspected = json.loads(pm.out("image", "inspect", IMAGE_TAG))[0]
    config = inspected.get("Config") or {}
    user = config.get("User") or "root"
    ports = sorted((config.get("ExposedPorts") or {}).keys())
    # podman reports the docker-format HEALTHCHECK beside Config, docker inside it
    health = (inspected.get("Healthcheck") or config.get("Healthcheck") or {}).get("Test") or []
    cmd = config.get("Cmd") or []
    report.log(f"image: user={user} exposed={ports} cmd={cmd}")
    report.log(f"image: healthcheck={health}")
    problems = []
    if user in ("root", "0") or user.startswith("0:"):
        problems.append(f"runs as root (User={user!r})")
    if ports != ["8000/tcp", "8080/tcp"]:
        problems.append(f"exposes {ports}, want 8000/tcp and 8080/tcp")
    if not any("/api/health" in part for part in health):
        problems.append(f"HEALTHCHECK does not call /api/health: {health}")
    if cmd != IMAGE_CMD:
        problems.append(f"CMD is {cmd}, want {' '.join(IMAGE_CMD)}")
    env = dict(item.split("=", 1) for item in config.get("Env") or [])
    if env.get("NUMBA_CPU_NAME") != "generic" or not env.get("NUMBA_CACHE_DIR"):
        problems.append(f"NUMBA_CACHE_DIR / NUMBA_CPU_NAME=generic not set: {env}")
    else:
        index_files = pm.podman("run", "--rm", "--entrypoint", "find", IMAGE_TAG, env["NUMBA_CACHE_DIR"],
                                "-name", "*.nbi", check=False).stdout.decode().split()
        report.log(f"image: {len(index_files)} numba cache index files in {env['NUMBA_CACHE_DIR']}")
        if not index_files:
            problems.append(f"no numba cache in the image's {env['NUMBA_CACHE_DIR']}")
    if problems:
        raise AssertionError("image metadata: " + "; ".join(problems))


def service_log(pm: PodmanSandbox, container: str, lines: int = 40) -> str:
    """The container's last log lines, without alembic's plugin chatter and viser's banner."""
    logs = pm.podman("logs", "--tail", str(lines), container, check=False)
    text = (logs.stdout + logs.stderr).decode(errors="replace")
    noise = ("alembic.runtime.plugins", "│", "╭", "╰")
    return "\n".join(line for line in text.splitlines() if not any(n in line for n in noise))


def time_to_serve(pm: PodmanSandbox, report: SmokeReport, options: list[str]) -> tuple[str, float, dict]:
    """`podman run -d` of the image's CMD with OPTIONS (plus free API/console ports); returns
    (container id, seconds from `podman run` until /api/health reports the loop, the health)."""
    api_port, console_port = free_port(), free_port()
    while console_port == api_port:
        console_port = free_port()
    start = time.monotonic()
    container = pm.run_detached(IMAGE_TAG, options=[
        "-e", f"ICPG_PORT={api_port}", "-e", f"ICPG_CONSOLE_PORT={console_port}", *options])
    report.log(f"container {container[:12]}: image CMD {' '.join(options)}, API on :{api_port}, "
               f"console on :{console_port}")

    def alive() -> bool:
        state = pm.podman("inspect", "--format", "{{.State.Running}}", container, check=False)
        return state.stdout.decode().strip() == "true"

    health = wait_for_health(f"http://127.0.0.1:{api_port}/api/health", start + STARTUP_TIMEOUT_S, alive)
    elapsed = time.monotonic() - start
    # the same from the moment the container's process started (podman's StartedAt), for the log
    started = pm.podman("inspect", "--format", "{{.State.StartedAt.UnixNano}}", container,
                        check=False).stdout.decode().strip()
    since_started = time.time() - int(started) / 1e9 if started.isdigit() else float("nan")
    report.log(f"container {container[:12]} served {elapsed:.1f} s after `podman run` was called, "
               f"{since_started:.1f} s after its process started")
    return container, elapsed, health


def smoke(report: SmokeReport | None = None, cache_dir: Path | None = None,
          compare_cold: bool = False) -> SmokeReport:
    """The whole smoke run; raises on the first failed check (after cleaning up).

    With COMPARE_COLD, a second container of the same image is started with an empty numba
    cache (what every new container did before the cache was compiled into the image) and its
    time to serve reported beside the first one's.
    """
    report = report or SmokeReport()
    cache_dir = cache_dir if cache_dir is not None else default_cache_dir()
    cache_dir.mkdir(parents=True, exist_ok=True)
    total_start = time.monotonic()

    def step(name: str, start: float) -> None:
        report.timings[name] = time.monotonic() - start
        report.log(f"[{report.timings[name]:6.1f} s] {name}")

    pm = PodmanSandbox(log=report.log)
    report.sandbox_root = pm.root
    container = None
    try:
        report.log(f"podman sandbox: {pm.root} (overlay, runc, netns=host, private config)")
        start = time.monotonic()
        ensure_python_standin(pm, cache_dir, log=report.log)
        report.base_is_standin = pm.out(
            "image", "inspect", "--format",
            '{{index .Config.Labels "org.icpg.base-standin"}}', STANDIN_TAG) == "true"
        step("base image (local stand-in for python:3.11-slim)", start)

        start = time.monotonic()
        wheels = wheelhouse_dir(cache_dir)
        build_wheelhouse.download(wheels, log=report.log)
        try:
            debs = build_wheelhouse.download_debs(wheels, log=report.log)
        except RuntimeError:   # no package lists yet on a new machine
            subprocess.run(["apt-get", "update", "-qq"], check=True, stdin=subprocess.DEVNULL)
            debs = build_wheelhouse.download_debs(wheels, log=report.log)
        size = sum(p.stat().st_size for p in wheels.glob("*.whl"))
        report.log(f"wheelhouse: {len(list(wheels.glob('*.whl')))} wheels, {size / 2**20:.0f} MiB, "
                   f"debs {debs}, in {wheels}")
        step("wheelhouse", start)

        start = time.monotonic()
        context = pm.root / "context"
        files = assemble_context(context, wheels)
        report.log(f"build context: {files} repo files + the wheelhouse")
        # --network none: the build must not need any network, as on an air-gapped clinic LAN
        pm.build(context, tag=IMAGE_TAG, build_args={"WHEELHOUSE": "wheelhouse"}, network="none",
                 timeout=1200)
        shutil.rmtree(context, ignore_errors=True)
        report.image_bytes = int(pm.out("image", "inspect", "--format", "{{.Size}}", IMAGE_TAG))
        report.log(f"image: {IMAGE_TAG} built, {report.image_bytes / 1e6:.0f} MB "
                   f"({report.image_bytes / 2**20:.0f} MiB)")
        step("podman build --pull=never --network none --build-arg WHEELHOUSE=wheelhouse", start)
        check_image_config(pm, report)

        start = time.monotonic()
        container, report.serve_after_s, report.health = time_to_serve(pm, report, [])
        api_port = int(pm.out("exec", container, "printenv", "ICPG_PORT"))
        console_port = int(pm.out("exec", container, "printenv", "ICPG_CONSOLE_PORT"))
        report.log(f"GET /api/health -> {json.dumps(report.health)}")
        report.log(f"the service's start, as it logged it:\n{service_log(pm, container)}")
        step("podman run until /api/health reports the loop running", start)
        # "degraded" only for missed deadlines is the 2 shared cores of a test machine, not the image
        other = [r for r in report.health.get("reasons", []) if "deadlines" not in r]
        if report.health.get("status") != "ok" and other:
            raise AssertionError(f"/api/health is not ok: {report.health}")

        start = time.monotonic()
        report.frame = one_websocket_frame(f"ws://127.0.0.1:{api_port}/ws/reference")
        joints = len(report.frame.get("q", []))
        report.log(f"WS /ws/reference -> seq={report.frame.get('seq')} t={report.frame.get('t')} "
                   f"motion={report.frame.get('motion')!r} joints={joints}")
        missing = {"seq", "t", "phase", "motion", "q", "dq", "ddq"} - set(report.frame)
        if missing or joints == 0:
            raise AssertionError(f"websocket frame lacks {sorted(missing)} or joints: {report.frame}")

        status, body = http_get(f"http://127.0.0.1:{console_port}/", timeout=10)
        report.console_bytes = len(body)
        report.log(f"GET console :{console_port}/ -> HTTP {status}, {len(body)} bytes")
        if status != 200 or b"<html" not in body.lower():
            raise AssertionError(f"console page: HTTP {status}, body starts {body[:200]!r}")

        healthcheck = pm.podman("healthcheck", "run", container, check=False, timeout=60)
        verdict = (healthcheck.stdout + healthcheck.stderr).decode().strip() or "healthy"
        report.log(f"podman healthcheck run -> exit {healthcheck.returncode} ({verdict})")
        if healthcheck.returncode != 0:
            raise AssertionError(f"the image's HEALTHCHECK failed: {verdict}")
        uid = pm.out("exec", container, "id", "-u")
        report.log(f"service runs as uid {uid}")
        if uid == "0":
            raise AssertionError("the service runs as root inside the container")
        writable = pm.podman("exec", container, "test", "-w", "/home/icpg/data", check=False)
        report.log(f"/home/icpg/data (ICPG_HISTORY_PATH's folder) writable by the service: "
                   f"{writable.returncode == 0}")
        if writable.returncode != 0:
            raise AssertionError("/home/icpg/data is not writable by the service user")
        step("checks from the host (health, websocket, console, healthcheck)", start)
        if compare_cold:
            start = time.monotonic()
            pm.podman("stop", "-t", "10", container, check=False, timeout=60)
            cold, report.cold_serve_after_s, _ = time_to_serve(
                pm, report, ["-e", "NUMBA_CACHE_DIR=/tmp/numba-empty"])
            report.log(f"with an empty numba cache the container served after "
                       f"{report.cold_serve_after_s:.1f} s (with the image's cache: "
                       f"{report.serve_after_s:.1f} s)")
            pm.podman("stop", "-t", "10", cold, check=False, timeout=60)
            step("peer: a container with an empty numba cache", start)
        # checked last, so a slow start still reports everything else
        if report.serve_after_s > SERVE_WITHIN_S:
            raise AssertionError(f"the new container served after {report.serve_after_s:.1f} s, "
                                 f"not within {SERVE_WITHIN_S:.0f} s of `podman run`")
    except BaseException:
        if container is not None:
            logs = pm.podman("logs", "--tail", "60", container, check=False)
            report.log("container log (last 60 lines):\n" + (logs.stdout + logs.stderr).decode(errors="replace"))
        raise
    finally:
        start = time.monotonic()
        if container is not None:
            stop_start = time.monotonic()
            pm.podman("stop", "-t", "10", container, check=False, timeout=60)
            report.log(f"podman stop (SIGTERM, graceful shutdown): {time.monotonic() - stop_start:.1f} s")
        report.cleanup_problems = pm.close()
        for problem in report.cleanup_problems:
            report.log(f"cleanup problem: {problem}")
        report.log(f"cleanup: containers and images removed by id; {pm.root} "
                   f"{'still exists' if pm.root.exists() else 'removed'}")
        step("cleanup", start)
        report.timings["total"] = time.monotonic() - total_start
    if report.cleanup_problems:
        raise AssertionError(f"cleanup incomplete: {report.cleanup_problems}")
    report.log(f"image size {report.image_bytes / 1e6:.0f} MB; a new container served "
               f"/api/health {report.serve_after_s:.1f} s after `podman run`")
    report.log(f"container smoke test passed in {report.timings['total']:.0f} s. NOTE: the base "
               f"image was a LOCAL STAND-IN for python:3.11-slim (debootstrap bookworm + Debian "
               f"python3 3.11), not the registry image.")
    return report


def main() -> int:
    reason = missing_tools()
    if reason:
        print(f"container smoke test cannot run: {reason}", file=sys.stderr)
        return 2
    smoke(compare_cold="--compare-cold" in sys.argv[1:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
