"""Benchmark of the motion library builder and the full rehabilitation scenario, in one run.

Prints:
  1. `icpg motions build --robot iiwa` as a library call (specs -> JSON, into a temporary folder),
     best of 3, with each motion's harmonics and fit error;
  2. the full rehab scenario (paper's 120 s timeline, CPG at 1 kHz + simulated iiwa) split into
     simulation, checks, CSV and figures, and `icpg scenario rehab -o DIR` as a whole process
     from the shell (imports and numba compilation included). Target: under 15 s.

Run: .venv/bin/python bench/bench_library.py
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

TARGET_S = 15.0


def bench_build() -> None:
    from motions.build import build_library

    times = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as out:
            report = build_library("iiwa", out=out)
            times.append(report.seconds)
    print(f"library build (iiwa, {len(report.records)} motions): best {min(times):.2f} s, "
          f"runs {', '.join(f'{t:.2f}' for t in times)} s")
    for rec in report.records:
        extra = (f"harmonics {rec['harmonics']:>2}, fit error {rec['fit_error_mm']:.4f} mm, "
                 f"T_min {rec['t_min']:.2f} s" if rec["kind"] == "periodic" else "posture")
        print(f"    {rec['name']:<18} {extra}")


def bench_rehab() -> None:
    from experiments.rehab import check_rehab, run_rehab, write_csv
    from experiments.rehab_figures import write_figures

    with tempfile.TemporaryDirectory() as out:
        c0 = time.process_time()
        t0 = time.perf_counter()
        run = run_rehab()
        t1 = time.perf_counter()
        report = check_rehab(run)
        t2 = time.perf_counter()
        write_csv(run, os.path.join(out, "rehab.csv"))
        t3 = time.perf_counter()
        write_figures(run, out)
        t4 = time.perf_counter()
        c4 = time.process_time()
    steps = round(run.timeline.duration / run.dt)
    print(f"rehab scenario, in process: simulation {t1 - t0:.2f} s ({steps} steps, "
          f"{(t1 - t0) / steps * 1e6:.1f} us per CPG + arm step), checks {t2 - t1:.2f} s, "
          f"CSV {t3 - t2:.2f} s ({len(run.t)} rows), figures {t4 - t3:.2f} s; total {t4 - t0:.2f} s wall, "
          f"{c4 - c0:.2f} s CPU")
    print(f"    checks {'all PASS' if report.passed else 'FAILED'}; "
          f"max |mq - q| {report.tracking['measured vs reference: max |mq - q| (deg)']:.3f} deg, "
          f"RMS end-effector tracking {report.tracking['measured vs reference: RMS end-effector distance (mm)']:.3f} mm")

    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "icpg.cli", "scenario", "rehab", "-o", out, "-q"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    status = "OK" if proc.returncode == 0 else f"exit {proc.returncode}"
    verdict = "under" if wall < TARGET_S else "OVER"
    print(f"`icpg scenario rehab -o DIR` as a process: {wall:.2f} s wall, {cpu:.2f} s CPU ({status}), "
          f"{verdict} the {TARGET_S:g} s target; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
          "(wall above CPU means the machine was shared)")
    if proc.returncode != 0:
        print(proc.stdout[-2000:], proc.stderr[-2000:])


def main() -> int:
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
    bench_build()
    bench_rehab()
    return 0


if __name__ == "__main__":
    sys.exit(main())
