"""`icpg scenario biped` and `icpg scenario biped-modes`.

    icpg scenario biped -o DIR [--until T] [--phase-on-switch support|nearest|keep]
                               [--switch-at early-single-support|mid-stance|double-support|time] [--no-figures]
        the paper's timeline from standing (B=40, K=30, D=60, gamma=10); writes DIR/biped.csv
        (100 rows/s: t, phase, motion, q1..q6, dq1..dq6, zmp_x, support_min, support_max; joint
        order theta1..theta5, theta0, rad) and the figures, and prints the checks.
    icpg scenario biped-modes -o DIR [--until T]
        standing -> 50 cm / 2 s with gamma = 0 (AS) and gamma = 10 (AOS) at equal control
        effort; writes DIR/biped_modes.csv and DIR/biped_modes.png, prints convergence times.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

from cpg.csvtable import Column, matrix_columns
from cpg.csvtable import write_csv as write_table
from experiments.biped import contact, figures, run
from experiments.biped import model as M

CSV_RATE = 100.0          # rows per second
CONVERGED = 0.01          # |e1| below this counts as converged
MODES_GAIT = "walk_L50_T2"
MODES_T_END = 12.0        # three strides of the 50 cm / 2 s gait


def write_csv(result, path: str, rate: float = CSV_RATE) -> int:
    """Write the run at `rate` rows/s; returns the number of rows."""
    h = result.t[1] - result.t[0]
    every = max(1, int(round(1.0 / (rate * h))))
    idx = np.arange(0, result.t.size, every)
    rep = result.replay
    names = ["standing" if k < 0 else result.names[k] for k in result.motion[idx]]
    write_table([Column("t", result.t[idx], ".4f"), Column("phase", result.phase[idx], ".6f"), Column("motion", names, ""),
                 *matrix_columns("q", result.y[idx], ".6f"), *matrix_columns("dq", result.dy[idx], ".6f"),
                 Column("zmp_x", rep.zmp_x[idx], ".5f"), Column("support_min", rep.support_min[idx], ".5f"),
                 Column("support_max", rep.support_max[idx], ".5f")], path)
    return idx.size


def checks(result) -> dict:
    """The numbers the issue asks for, per window and overall."""
    rep = result.replay
    h = result.t[1] - result.t[0]
    margin = rep.zmp_margin
    windows = []
    for k, name in enumerate(result.names):
        m = result.window(k)
        if not m.any():
            continue
        out = m & (margin <= 0)
        windows.append({"motion": name, "start": result.switch_times[k], "requested": result.requested_times[k],
                        "blend": result.blends[k], "zmp_margin_min": float(margin[m].min()),
                        "zmp_outside_s": float(out.sum() * h),
                        "foot_below_ground_max": float(max(0.0, -rep.other_height[m].min()))})
    lim = run.limit_margins(result)
    return {"windows": windows, "zmp_margin_min": float(margin.min()),
            "zmp_outside_s": float((margin <= 0).sum() * h),
            "position_margin_deg": lim["position_margin_deg"], "max_speed_deg_s": lim["max_speed_deg_s"],
            "phase_offsets": result.phase_offsets(), "support_changes": len(rep.switches),
            "distance_walked": float(rep.root_x[-1])}


def _timeline_until(t_end: float):
    return tuple((t, n) for t, n in run.PAPER_TIMELINE if t < t_end)


def biped_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="icpg scenario biped",
                                description="the paper's walking timeline from standing (B=40, K=30, D=60, "
                                            "gamma=10): writes DIR/biped.csv (100 rows/s) and the figures, "
                                            "prints the checks")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--until", type=float, default=run.PAPER_T_END, help="stop at this time (s), default 70")
    p.add_argument("--phase-on-switch", choices=["support", "nearest", "keep"], default=run.PHASE_ON_SWITCH,
                   help="support (default): keep the stride share and morph old -> new gait; nearest / keep: "
                        "the CPG's own switch (with a blend)")
    p.add_argument("--switch-at", choices=[*run.SWITCH_FRACTIONS, "time"], default=run.SWITCH_AT,
                   help="when a timeline entry takes effect: at the next such instant of the gait in use "
                        "(default early-single-support: 0.15 T after a landing) or at its time")
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    if not (0 < args.until <= 200):
        print(f"icpg scenario biped: --until is {args.until}; allowed: 0 < T <= 200 s", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    result = run.run_timeline(_timeline_until(args.until), t_end=args.until, phase_on_switch=args.phase_on_switch,
                              switch_at=args.switch_at)
    rows = write_csv(result, os.path.join(args.out, "biped.csv"))
    c = checks(result)
    print(f"biped: {args.until:g} s simulated in {time.perf_counter() - t0:.1f} s (RK4 dt {run.DT * 1e6:g} us, "
          f"phase on switch: {args.phase_on_switch}, switch at: {args.switch_at}); {rows} CSV rows -> {os.path.join(args.out, 'biped.csv')}")
    for w in c["windows"]:
        print(f"  asked {w['requested']:5.1f} s, from {w['start']:6.3f} s (blend {w['blend']:.2f} s) {w['motion']:<14} ZMP margin min {w['zmp_margin_min'] * 100:8.1f} cm, "
              f"outside {w['zmp_outside_s'] * 1000:7.1f} ms, swing foot below ground up to {w['foot_below_ground_max'] * 1000:5.1f} mm")
    print("  phi - t settled per gait window: " + ", ".join(
        f"{o['motion']}@{o['start']:g}s {o['offset']:+.3f} s (spread {o['spread'] * 1000:.1f} ms)" for o in c["phase_offsets"]))
    print("  bound margin (deg): " + " ".join(f"{n} {v:.1f}" for n, v in zip(M.JOINT_NAMES, c["position_margin_deg"])))
    print("  peak speed (deg/s): " + " ".join(f"{n} {v:.1f}" for n, v in zip(M.JOINT_NAMES, c["max_speed_deg_s"])))
    ok = c["zmp_outside_s"] == 0.0
    print(f"  ZMP inside the support polygon at every sample: {'yes' if ok else 'NO'} "
          f"(outside {c['zmp_outside_s'] * 1000:.1f} ms in all; {c['support_changes']} support changes, "
          f"{c['distance_walked']:.2f} m walked)")
    if not args.no_figures:
        out = args.out
        paths = [figures.joints(result, os.path.join(out, "biped_joints.png")),
                 figures.phase_portraits(result, os.path.join(out, "biped_phase_portraits.png")),
                 figures.phase_offset(result, c["phase_offsets"], os.path.join(out, "biped_phase_offset.png")),
                 figures.zmp(result, os.path.join(out, "biped_zmp.png")),
                 figures.snapshots(result, os.path.join(out, "biped_snapshots.png"))]
        print("  figures: " + ", ".join(paths))
    return 0


MODES_DT = 1e-4           # the 50 cm / 2 s gait is not stiff: 0.1 ms RK4 matches 20 us (see tests)
MODES_TORQUE_EVERY = 4    # torques every 4th 0.5 ms sample (2 ms)


def mode_run(gamma: float, scale: float, t_end: float = MODES_T_END, library=None, dt: float = MODES_DT) -> dict:
    """Standing -> MODES_GAIT with gains (40, 30, 60) * scale and this gamma.

    Returns |e1| (shape-space error norm), |tau| (RNEA with the support foot welded, N m), and
    the convergence effort: the integral over the run of |tau - tau_d|^2, tau_d the torques of
    the desired motion at the CPG's phase (f(phi), f'(phi), f''(phi)) with the same support, so
    only what converging costs counts (the steady gait's own torques cancel)."""
    gains = {"B": 40.0 * scale, "K": 30.0 * scale, "D": 60.0 * scale, "gamma": gamma}
    every = max(1, int(round(0.0005 / dt)))
    r = run.run_timeline(((0.0, MODES_GAIT),), t_end=t_end, gains=gains, library=library, dt=dt,
                         sample_every=every, blend_share=None, blend_posture=0.0)   # the paper's switch
    e1n = np.linalg.norm(r.e1, axis=1)
    sel = slice(None, None, MODES_TORQUE_EVERY)
    roots = r.replay.root[sel]
    tau = contact.torques(r.y[sel], r.dy[sel], r.ddy[sel], roots)
    motion = r.library[MODES_GAIT].motion
    f, f1, f2, _ = motion.evaluate_many(r.phase[sel])
    tau_d = contact.torques(f, f1, f2, roots)
    t_tau = r.t[sel]
    effort = float(np.trapezoid(np.sum((tau - tau_d) ** 2, axis=1), t_tau))
    return {"gamma": gamma, "scale": scale, "t": r.t, "e1_norm": e1n, "t_tau": t_tau,
            "tau_norm": np.linalg.norm(tau, axis=1), "tau_error_norm": np.linalg.norm(tau - tau_d, axis=1),
            "effort": effort,
            "t_conv": run.convergence_time(r.t, e1n, CONVERGED), "threshold": CONVERGED, "result": r}


def match_effort(target: float, lo: float = 0.25, hi: float = 4.0, iterations: int = 8, t_end: float = MODES_T_END,
                 library=None) -> dict:
    """Scale the AS (gamma = 0) gains so its convergence effort equals `target` (bisection on
    the log of the scale; the effort grows with the gains); returns the closest run found."""
    runs = {s: mode_run(0.0, s, t_end, library) for s in (lo, hi)}
    if not (runs[lo]["effort"] <= target <= runs[hi]["effort"]):
        return min(runs.values(), key=lambda r: abs(r["effort"] - target))
    best = min(runs.values(), key=lambda r: abs(r["effort"] - target))
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        r = mode_run(0.0, mid, t_end, library)
        if abs(r["effort"] - target) < abs(best["effort"] - target):
            best = r
        if r["effort"] < target:
            lo = mid
        else:
            hi = mid
    return best


def modes_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="icpg scenario biped-modes", description="AS vs AOS from standing")
    p.add_argument("-o", "--out", required=True)
    p.add_argument("--until", type=float, default=MODES_T_END, help="run length (s), default 12 (3 strides)")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    aos = mode_run(10.0, 1.0, args.until)
    as_ = match_effort(aos["effort"], t_end=args.until)
    runs = {"AOS gamma=10, gains x1": aos, f"AS gamma=0, gains x{as_['scale']:.3f}": as_}
    rows = np.arange(0, aos["t_tau"].size, 5)
    write_table([Column("t", aos["t_tau"][rows], ".4f"), Column("e1_aos", aos["e1_norm"][2 * rows], ".6g"),
                 Column("e1_as", as_["e1_norm"][2 * rows], ".6g"), Column("tau_aos", aos["tau_norm"][rows], ".4f"),
                 Column("tau_as", as_["tau_norm"][rows], ".4f")], os.path.join(args.out, "biped_modes.csv"))
    path = figures.modes(runs, os.path.join(args.out, "biped_modes.png"))
    print(f"biped-modes: standing -> {MODES_GAIT}, {args.until:g} s each, {time.perf_counter() - t0:.1f} s")
    print(f"  effort = integral of |tau - tau_desired|^2 dt over the run (RNEA, support foot welded); AS gains scaled by "
          f"{as_['scale']:.3f} to match: AOS {aos['effort']:.4g}, AS {as_['effort']:.4g} "
          f"({100 * (as_['effort'] / aos['effort'] - 1):+.2f} %)")
    for label, r in runs.items():
        print(f"  {label:<28} |e1| < {CONVERGED} from t = {r['t_conv']:.3f} s")
    faster = aos["t_conv"] < as_["t_conv"]
    print(f"  AOS converges {'faster' if faster else 'NOT faster'} than AS at equal effort; figure: {path}")
    return 0


def main(argv: list[str]) -> int:
    """argv[0] is 'biped' or 'biped-modes'; returns the exit status."""
    argv = list(argv)
    if not argv or argv[0] not in ("biped", "biped-modes"):
        print(f"experiments.biped.scenario: first argument is {argv[:1]}; allowed: 'biped', 'biped-modes'", file=sys.stderr)
        return 2
    return biped_main(argv[1:]) if argv[0] == "biped" else modes_main(argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
