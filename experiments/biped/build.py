"""`icpg scenario biped-gaits`: design the five gaits and the standing posture and write them as
JSON under experiments/biped/library/ (or --out DIR).

    icpg scenario biped-gaits [--out DIR]
    icpg scenario biped-gaits --list [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from experiments.biped import catalog, gait
from experiments.biped import model as M


def build_library(out_dir: str | None = None) -> list[tuple[dict, str]]:
    """Design every gait of gait.PAPER_GAITS and the standing posture; write one JSON each.

    Returns [(record, path)] in timeline order. Stale *.json files in out_dir are removed.
    Raises ValueError if a designed gait leaves the joint bounds or the speed limit."""
    from cpg import ConstantMotion

    out_dir = catalog.DEFAULT_DIRECTORY if out_dir is None else out_dir
    os.makedirs(out_dir, exist_ok=True)
    limits = M.joint_limits()
    written = []
    first = None
    for order, spec in enumerate(gait.PAPER_GAITS):
        design = gait.design_gait(spec)
        motion = design.motion()
        motion.check(limits)          # raises InfeasibleMotionError / PeriodTooShortError
        first = first or design
        info = {"order": order, "ds_fraction": spec.ds_fraction, "clearance": spec.swing_clearance,
                "zmp_roll": spec.roll, "phase_shift": design.phase_shift, **design.metrics}
        desc = (f"walk, step {spec.step_length * 100:g} cm every {spec.step_time:g} s (stride {spec.stride_period:g} s), "
                f"hip {design.hip_height:.3f} m, ZMP margin {design.metrics['zmp_margin_min'] * 100:.1f} cm")
        written.append(catalog.record_of(spec.name, "periodic", desc, motion, spec.step_length, spec.step_time, info))
    f0 = first.motion().evaluate(0.0)[0]
    stand = gait.standing_posture(first.hip_height, float(f0[5]))
    posture = ConstantMotion(position=stand, name=gait.STANDING_NAME)
    lo, hi = np.radians(M.LOWER_DEG), np.radians(M.UPPER_DEG)
    if np.any(stand <= lo) or np.any(stand >= hi):
        raise ValueError(f"standing posture {np.degrees(stand).round(2)} deg is outside the bounds")
    k = M.kinematics(stand)
    info = {"order": len(gait.PAPER_GAITS), "hip_height": first.hip_height,
            "com_x": float(M.total_com(k.coms)[0, 0]), "support": [-M.HEEL_LENGTH, M.TOE_LENGTH],
            "position_margin_deg_min": float(np.degrees(np.minimum(stand - lo, hi - stand)).min())}
    written.append(catalog.record_of(gait.STANDING_NAME, "posture",
                                     f"standing, feet side by side, hip {first.hip_height:.3f} m, COM above the middle of the soles",
                                     posture, 0.0, None, info))
    paths = []
    keep = set()
    for rec in written:
        path = os.path.join(out_dir, f"{rec['name']}.json")
        with open(path, "w") as fh:
            json.dump(rec, fh, indent=1)
            fh.write("\n")
        paths.append(path)
        keep.add(os.path.basename(path))
    for fname in os.listdir(out_dir):
        if fname.endswith(".json") and fname not in keep:
            os.remove(os.path.join(out_dir, fname))
    return list(zip(written, paths))


def main(argv: list[str]) -> int:
    """`icpg scenario biped-gaits [--out DIR]`; returns the exit status."""
    parser = argparse.ArgumentParser(prog="icpg scenario biped-gaits",
                                     description="design the biped's ZMP gaits and write the library JSON")
    parser.add_argument("--out", default=None, help="output folder (default experiments/biped/library)")
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    try:
        done = build_library(args.out)
    except ValueError as exc:
        print(f"icpg scenario biped-gaits: {exc}", file=sys.stderr)
        return 1
    for rec, path in done:
        d = rec["design"]
        if rec["kind"] == "periodic":
            print(f"{rec['name']:<14} stride {rec['nominal_period']:>4g} s  harmonics {rec['harmonics']:>2}  "
                  f"ZMP margin {d['zmp_margin_min'] * 100:5.1f} cm  bound margin {d['position_margin_deg_min']:5.1f} deg  "
                  f"peak speed {max(d['max_speed_deg_s']):5.1f} deg/s  T_min {d['t_min']:.2f} s  -> {path}")
        else:
            print(f"{rec['name']:<14} posture  bound margin {d['position_margin_deg_min']:.1f} deg  -> {path}")
    print(f"built {len(done)} biped motions in {time.perf_counter() - t0:.2f} s")
    return 0


def list_main(argv: list[str]) -> int:
    """`icpg scenario biped-gaits --list [--dir DIR]`."""
    parser = argparse.ArgumentParser(prog="icpg scenario biped-gaits --list")
    parser.add_argument("--dir", default=None)
    args = parser.parse_args(argv)
    try:
        lib = catalog.load_gaits(args.dir)
    except (ValueError, FileNotFoundError) as exc:
        print(f"icpg scenario biped-gaits --list: {exc}", file=sys.stderr)
        return 1
    for e in lib.values():
        print(f"{e.name:<14} {e.kind:<8} {e.description}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
