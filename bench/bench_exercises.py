"""Benchmark of a live-designed exercise: a 10 cm circle built in the worker process and in-process.

Prints, in one run on the same machine:
  1. the worker's start (spawn, imports, robot model): what `start_worker()` costs once at service start;
  2. a 10 cm circle (horizontal, 10 s) built through `build_in_worker` with the worker warm,
     best of 3 and every run: what a therapist waits for (target: under 2 s);
  3. the same circle through `build_in_worker` on a cold worker (spawn included: the worst case,
     when nothing warmed it up);
  4. the same circle built in this process (`build_exercise`), best of 3: the worker's overhead is
     the difference.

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
    print(f"machine: {os.cpu_count()} CPUs, load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
