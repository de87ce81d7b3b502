"""Benchmark of the CPG core, with Ruckig (the reference online trajectory generator) as the peer.

Prints, in one run:
  1. median microseconds per RK4 step of a 7-joint bounded oscillator on an 8-harmonic motion,
     through the Python API (`osc.step()`), and inside the compiled loop (`osc.advance`), the
     latter also in CPU time of the thread (less sensitive to other load on the machine);
  2. the same step for a batch of 1000 oscillators stepped together (per oscillator);
  3. the plain-numpy reference step (the readable version the kernel is tested against);
  4. Ruckig 0.19: 7 joints, a new target every cycle (recalculating `update`);
  5. `icpg simulate` of 120 s of that oscillator at 1 kHz (sampling every 1000 steps) as a whole
     process from the shell, against a Python loop of 120,000 recalculating Ruckig updates, also
     as a whole process: each the median of 3 runs, in wall time and in CPU time (user + sys);
  6. the targets with met / MISSED: the step in the compiled loop <= 1.5 us, the simulate process
     <= 0.5x the Ruckig loop process (wall; the CPU-time ratio beside it), and the load average
     (other work on the machine slows both sides, not always equally).

Run: .venv/bin/python bench/bench_cpg.py
"""

from __future__ import annotations

import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import cpg
from cpg import kernel, reference

N_JOINTS, HARMONICS = 7, 8
DEG = math.pi / 180


def iiwa_like_setup():
    """The paper's iiwa limits (+-170/120 deg, 40 deg/s) and a random 8-harmonic motion inside them."""
    rng = np.random.default_rng(7)
    upper = np.array([170, 120, 170, 120, 170, 120, 170]) * DEG
    limits = cpg.JointLimits(-upper, upper, np.full(N_JOINTS, 40 * DEG))
    decay = 1.0 / np.arange(1, HARMONICS + 1) ** 2
    motion = cpg.FourierMotion(rng.uniform(-0.5, 0.5, N_JOINTS), rng.normal(0, 0.1, (N_JOINTS, HARMONICS)) * decay,
                               rng.normal(0, 0.1, (N_JOINTS, HARMONICS)) * decay, period=10.0, name="bench")
    return limits, motion


#: The targets of the speed issue: the step in the compiled loop (us), simulate / Ruckig (processes).
STEP_TARGET_US, PROCESS_RATIO_TARGET = 1.5, 0.5


def median_us(fn, inner: int, repeats: int = 30, clock=time.perf_counter) -> float:
    """Median over `repeats` of fn(inner)'s time per inner iteration (us), by `clock`."""
    times = []
    for _ in range(repeats):
        start = clock()
        fn(inner)
        times.append((clock() - start) / inner * 1e6)
    return statistics.median(times)


def process_times(cmd: list[str], runs: int = 3) -> tuple[float, float]:
    """Median wall and CPU (user + sys) seconds of `runs` runs of the command as a child process."""
    walls, cpus = [], []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def bench_cpg_steps(limits, motion) -> dict[str, float]:
    osc = cpg.BoundedOscillator(limits, cpg.Gains(B=15, K=10, D=25, gamma=10), motion,
                                position=np.zeros(N_JOINTS), velocity=np.zeros(N_JOINTS))
    osc.advance(10)  # compile / load the cache outside the timing

    def python_steps(count):
        step = osc.step
        for _ in range(count):
            step()

    result = {"cpg_step_python_us": median_us(python_steps, 2000),
              "cpg_step_compiled_loop_us": median_us(osc.advance, 20000),
              "cpg_step_compiled_loop_cpu_us": median_us(osc.advance, 20000, clock=time.thread_time)}

    batch = 1000
    X = np.tile(osc._x, (batch, 1))
    X[:, :N_JOINTS] += np.random.default_rng(1).normal(0, 0.3, (batch, N_JOINTS))
    Kd = np.zeros_like(X)
    A = kernel.make_aux(batch)
    for i in range(batch):
        kernel.rhs(X[i], *osc._model_k, osc._data.trig, Kd[i], A[i])
    status = np.zeros(batch, dtype=np.int64)
    args = (osc.dt, *osc._model_k, *osc._data, status)
    kernel.step_batch(X, Kd, A, *args)

    def batch_steps(count):
        for _ in range(count):
            kernel.step_batch(X, Kd, A, *args)

    result["cpg_batch1000_per_oscillator_us"] = median_us(batch_steps, 5, repeats=10) / batch

    model = osc._reference_model
    x = osc.state
    result["numpy_reference_step_us"] = median_us(
        lambda count: [reference.rk4_step(reference.bounded_rhs, x, osc.dt, model) for _ in range(count)], 50, 5)
    return result


RUCKIG_LOOP = r"""
import math, sys, time
from ruckig import InputParameter, OutputParameter, Ruckig
steps = int(sys.argv[1])
n = 7
otg, inp, out = Ruckig(n, 0.001), InputParameter(n), OutputParameter(n)
inp.current_position = [0.0] * n
inp.current_velocity = [0.0] * n
inp.current_acceleration = [0.0] * n
inp.max_velocity = [0.698] * n
inp.max_acceleration = [3.0] * n
inp.max_jerk = [30.0] * n
clock = time.perf_counter
t0 = clock()
in_update = 0.0
for i in range(steps):
    t = i * 0.001
    # a new target every cycle: a point moving on a cyclic path, as a CPG reference would
    inp.target_position = [0.3 * math.sin(0.628 * t + j) for j in range(n)]
    inp.target_velocity = [0.3 * 0.628 * math.cos(0.628 * t + j) for j in range(n)]
    u0 = clock()
    otg.update(inp, out)
    in_update += clock() - u0
    out.pass_to_input(inp)
print(f"{(clock() - t0) / steps * 1e6:.3f} {in_update / steps * 1e6:.3f}")
"""


def bench_ruckig() -> dict[str, float]:
    try:
        import ruckig  # noqa: F401
    except ImportError:
        return {}
    runs = [subprocess.run([sys.executable, "-c", RUCKIG_LOOP, "5000"], capture_output=True,
                           text=True, check=True).stdout.split() for _ in range(5)]
    wall, cpu = process_times([sys.executable, "-c", RUCKIG_LOOP, "120000"])
    return {"ruckig_cycle_us": statistics.median(float(r[0]) for r in runs),
            "ruckig_update_us": statistics.median(float(r[1]) for r in runs),
            "ruckig_120k_updates_process_s": wall, "ruckig_120k_updates_process_cpu_s": cpu}


def bench_simulate_process(limits, motion) -> tuple[float, float]:
    scenario = {
        "oscillator": "bounded", "limits": limits.to_dict(),
        "gains": {"B": 15, "K": 10, "D": 25, "gamma": 10},
        "dt": 0.001, "duration": 120.0, "sample_every": 1000,
        "initial": {"position": [0.0] * N_JOINTS, "velocity": [0.0] * N_JOINTS, "phase": 0.0},
        "motions": {"bench": motion.to_dict()},
        "timeline": [{"t": 0, "motion": "bench"}],
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.json"
        path.write_text(json.dumps(scenario))
        cmd = [str(Path(sys.executable).parent / "icpg"), "simulate", str(path), "-o", str(Path(tmp) / "o.csv"), "-q"]
        subprocess.run(cmd, check=True)  # warm the numba cache once
        return process_times(cmd)


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    load_before = os.getloadavg()
    limits, motion = iiwa_like_setup()
    res = bench_cpg_steps(limits, motion)
    res.update(bench_ruckig())
    res["icpg_simulate_120s_process_s"], res["icpg_simulate_120s_process_cpu_s"] = bench_simulate_process(limits, motion)
    load = (load_before[0], os.getloadavg()[0])
    step = res["cpg_step_compiled_loop_us"]
    print(f"CPG core benchmark ({N_JOINTS} joints, {HARMONICS} harmonics, dt = 1 ms, classic RK4)")
    print(f"  bounded oscillator, osc.step() from Python : {res['cpg_step_python_us']:8.2f} us/step (median)")
    print(f"  bounded oscillator, compiled loop (advance): {step:8.2f} us/step "
          f"({res['cpg_step_compiled_loop_cpu_us']:.2f} us in thread CPU time)")
    print(f"  batch of 1000 oscillators (step_batch)     : {res['cpg_batch1000_per_oscillator_us']:8.2f} us/oscillator-step")
    print(f"  plain-numpy reference step                 : {res['numpy_reference_step_us']:8.1f} us/step")
    sim, sim_cpu = res["icpg_simulate_120s_process_s"], res["icpg_simulate_120s_process_cpu_s"]
    if "ruckig_update_us" in res:
        peer, peer_cpu = res["ruckig_120k_updates_process_s"], res["ruckig_120k_updates_process_cpu_s"]
        res["step_over_ruckig_update"] = step / res["ruckig_update_us"]
        res["simulate_over_ruckig_process"], res["simulate_over_ruckig_process_cpu"] = sim / peer, sim_cpu / peer_cpu
        print(f"  peer: Ruckig 0.19 update(), new target     : {res['ruckig_update_us']:8.2f} us/update (median); "
              f"compiled-loop step / update = {res['step_over_ruckig_update']:.3f}")
        print(f"  peer: Ruckig cycle incl. making the target : {res['ruckig_cycle_us']:8.2f} us/cycle")
        print(f"  icpg simulate, 120 s at 1 kHz (process)    : {sim:8.3f} s wall, {sim_cpu:.3f} s CPU (median of 3)")
        print(f"  peer: 120,000 Ruckig updates (process)     : {peer:8.3f} s wall, {peer_cpu:.3f} s CPU (median of 3)")
        print(f"  simulate / Ruckig loop                     : {res['simulate_over_ruckig_process']:8.3f} wall, "
              f"{res['simulate_over_ruckig_process_cpu']:.3f} CPU")
        print(f"  targets: compiled-loop step <= {STEP_TARGET_US} us: {verdict(step <= STEP_TARGET_US)}; "
              f"simulate <= {PROCESS_RATIO_TARGET}x Ruckig loop: "
              f"{verdict(res['simulate_over_ruckig_process'] <= PROCESS_RATIO_TARGET)}")
    else:
        print(f"  icpg simulate, 120 s at 1 kHz (process)    : {sim:8.3f} s wall, {sim_cpu:.3f} s CPU (median of 3)")
        print(f"  targets: compiled-loop step <= {STEP_TARGET_US} us: {verdict(step <= STEP_TARGET_US)}; "
              "simulate vs Ruckig: ruckig not installed (`pip install -e .[bench]` for the peer)")
    print(f"  load average (1 min) at start / end: {load[0]:.2f} / {load[1]:.2f} ({os.cpu_count()} CPUs)")
    res["load_average_start"], res["load_average_end"] = load
    print(json.dumps({k: round(v, 4) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
