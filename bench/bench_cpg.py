"""Benchmark of the CPG core, with Ruckig (the reference online trajectory generator) as the peer.

Prints, in one run:
  1. median microseconds per RK4 step of a 7-joint bounded oscillator on an 8-harmonic motion,
     through the Python API (`osc.step()`), and inside the compiled loop (`osc.advance`);
  2. the same step for a batch of 1000 oscillators stepped together (per oscillator);
  3. the plain-numpy reference step (the readable version the kernel is tested against);
  4. Ruckig 0.19: 7 joints, a new target every cycle (recalculating `update`);
  5. `icpg simulate` of 120 s of that oscillator at 1 kHz (sampling every 1000 steps) as a whole
     process from the shell, against a Python loop of 120,000 recalculating Ruckig updates, also
     as a whole process.

Run: .venv/bin/python bench/bench_cpg.py
"""

from __future__ import annotations

import json
import math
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


def median_us(fn, inner: int, repeats: int = 30) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(inner)
        times.append((time.perf_counter() - start) / inner * 1e6)
    return statistics.median(times)


def bench_cpg_steps(limits, motion) -> dict[str, float]:
    osc = cpg.BoundedOscillator(limits, cpg.Gains(B=15, K=10, D=25, gamma=10), motion,
                                position=np.zeros(N_JOINTS), velocity=np.zeros(N_JOINTS))
    osc.advance(10)  # compile / load the cache outside the timing

    def python_steps(count):
        step = osc.step
        for _ in range(count):
            step()

    result = {"cpg_step_python_us": median_us(python_steps, 2000),
              "cpg_step_compiled_loop_us": median_us(osc.advance, 20000)}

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
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", RUCKIG_LOOP, "120000"], capture_output=True, check=True)
    return {"ruckig_cycle_us": statistics.median(float(r[0]) for r in runs),
            "ruckig_update_us": statistics.median(float(r[1]) for r in runs),
            "ruckig_120k_updates_process_s": time.perf_counter() - start}


def bench_simulate_process(limits, motion) -> float:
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
        times = []
        for _ in range(3):
            start = time.perf_counter()
            subprocess.run(cmd, check=True)
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> int:
    limits, motion = iiwa_like_setup()
    res = bench_cpg_steps(limits, motion)
    res.update(bench_ruckig())
    res["icpg_simulate_120s_process_s"] = bench_simulate_process(limits, motion)
    print(f"CPG core benchmark ({N_JOINTS} joints, {HARMONICS} harmonics, dt = 1 ms, classic RK4)")
    print(f"  bounded oscillator, osc.step() from Python : {res['cpg_step_python_us']:8.2f} us/step (median)")
    print(f"  bounded oscillator, compiled loop (advance): {res['cpg_step_compiled_loop_us']:8.2f} us/step")
    print(f"  batch of 1000 oscillators (step_batch)     : {res['cpg_batch1000_per_oscillator_us']:8.2f} us/oscillator-step")
    print(f"  plain-numpy reference step                 : {res['numpy_reference_step_us']:8.1f} us/step")
    if "ruckig_update_us" in res:
        print(f"  peer: Ruckig 0.19 update(), new target     : {res['ruckig_update_us']:8.2f} us/update (median)")
        print(f"  peer: Ruckig cycle incl. making the target : {res['ruckig_cycle_us']:8.2f} us/cycle")
        print(f"  icpg simulate, 120 s at 1 kHz (process)    : {res['icpg_simulate_120s_process_s']:8.3f} s")
        print(f"  peer: 120,000 Ruckig updates (process)     : {res['ruckig_120k_updates_process_s']:8.3f} s")
        ok_step = res["cpg_step_python_us"] <= res["ruckig_update_us"]
        ok_sim = res["icpg_simulate_120s_process_s"] <= res["ruckig_120k_updates_process_s"]
        print(f"  targets: step <= Ruckig update: {'met' if ok_step else 'MISSED'}; "
              f"simulate <= Ruckig loop: {'met' if ok_sim else 'MISSED'}")
    else:
        print(f"  icpg simulate, 120 s at 1 kHz (process)    : {res['icpg_simulate_120s_process_s']:8.3f} s")
        print("  (ruckig not installed: `pip install -e .[bench]` for the peer)")
    print(json.dumps({k: round(v, 4) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
