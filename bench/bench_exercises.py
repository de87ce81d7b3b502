"""Benchmark of a live-designed exercise: a 10 cm circle built in the worker process and in-process.

Prints, in one run on the same machine:
  1. the worker's start (spawn, imports, robot model): what `start_worker()` costs once at service start;
  2. a 10 cm circle (horizontal, 10 s) built through `build_in_worker` with the worker warm,
     best of 3 and every run: what a therapist waits for (target: under 2 s);
  3. the same circle through `build_in_worker` on a cold worker (spawn included: the worst case,
     when nothing warmed it up);
  4. the same circle built in this process (`build_exercise`), best of 3: the worker's overhead is
     the difference;
  5. end to end on a running service (`icpg serve` on a loopback port, token set, its worker warm):
     POST /api/exercises/preview of the circle for a patient, request sent -> answer with the path
     to draw received, best of 3 and every run (what the console's Preview waits for), and the
     POST /api/exercises that builds, adds and saves it.

Run: .venv/bin/python bench/bench_exercises.py
"""

from __future__ import annotations

import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

TARGET_S = 2.0


def main() -> int:
    from motions.exercises import CircleExercise, build_exercise, build_in_worker, shutdown_worker, start_worker

    spec = CircleExercise(name="circle10", radius=0.10, centre=(0.6, 0.0, 0.5), plane="horizontal", period=10.0)

    t0 = time.perf_counter()
    cold = build_in_worker(spec)
    cold_s = time.perf_counter() - t0
    shutdown_worker()

    t0 = time.perf_counter()
    start_worker()
    start_s = time.perf_counter() - t0
    worker = []
    for _ in range(3):
        t0 = time.perf_counter()
        built = build_in_worker(spec)
        worker.append(time.perf_counter() - t0)
    shutdown_worker()

    build_exercise(spec)  # load the robot in this process first (the worker's start does the same)
    local = []
    for _ in range(3):
        t0 = time.perf_counter()
        here = build_exercise(spec)
        local.append(time.perf_counter() - t0)

    assert here.harmonics == built.harmonics == cold.harmonics
    print(f"10 cm circle: {built.harmonics} harmonics, fit error {built.fit_error_mm:.4f} mm, "
          f"T_min {built.t_min:.2f} s, {spec.samples} IK samples")
    print(f"worker start (spawn + imports + robot model, once): {start_s:.2f} s")
    print(f"build in the warm worker: best {min(worker):.2f} s, runs {', '.join(f'{t:.2f}' for t in worker)} s "
          f"(target < {TARGET_S:g} s: {'met' if min(worker) < TARGET_S else 'MISSED'})")
    print(f"build in a cold worker (spawn included): {cold_s:.2f} s")
    print(f"build in-process: best {min(local):.2f} s, runs {', '.join(f'{t:.2f}' for t in local)} s; "
          f"worker overhead {min(worker) - min(local):+.2f} s")
    service = _through_the_service(spec)
    print(f"through the service (REST, token, warm worker): preview best {min(service['preview']):.2f} s, runs "
          f"{', '.join(f'{t:.2f}' for t in service['preview'])} s (target < {TARGET_S:g} s: "
          f"{'met' if min(service['preview']) < TARGET_S else 'MISSED'}); build + add + save "
          f"{service['build']:.2f} s")
    print(f"machine: {os.cpu_count()} CPUs, load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


def _through_the_service(spec) -> dict:
    """Time the preview and the build of `spec` over REST on a fresh `icpg serve` (seconds)."""
    import socket
    import subprocess
    import tempfile

    import httpx

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    token = "bench-exercises"
    headers = {"Authorization": f"Bearer {token}"}
    folder = tempfile.mkdtemp(prefix="icpg-bench-ex-")
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    server = subprocess.Popen([sys.executable, "-m", "icpg.cli", "serve", "--port", str(port),
                               "--no-console", "--token", token, "--history",
                               os.path.join(folder, "history.sqlite3")],
                              cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=120.0) as api:
            deadline = time.monotonic() + 120.0
            while True:
                try:
                    if api.get("/api/health").status_code == 200 and api.get("/api/patients").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or server.poll() is not None:
                    raise RuntimeError("icpg serve did not become healthy")
                time.sleep(0.2)
            lim = api.get("/api/robot").json()["limits"]
            margin = 0.09  # rad inside the robot's range on every joint
            patient = api.post("/api/patients", json={"code": "bench", "limits": {
                "lower": [v + margin for v in lim["lower"]], "upper": [v - margin for v in lim["upper"]],
                "max_velocity": lim["max_velocity"]}}).json()["id"]
            body = {"patient": patient, "name": spec.name, "shape": "circle", "radius": spec.radius,
                    "centre": list(spec.centre), "plane": spec.plane, "period": spec.period}
            api.post("/api/exercises/preview", json=body).raise_for_status()   # worker warm
            preview = []
            for _ in range(3):
                t0 = time.perf_counter()
                answer = api.post("/api/exercises/preview", json=body)
                preview.append(time.perf_counter() - t0)
                answer.raise_for_status()
                assert len(answer.json()["path"]) > 10
            t0 = time.perf_counter()
            api.post("/api/exercises", json=body).raise_for_status()
            build = time.perf_counter() - t0
    finally:
        server.terminate()
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
    return {"preview": preview, "build": build}


if __name__ == "__main__":
    raise SystemExit(main())
