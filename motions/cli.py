"""`icpg motions build|list`: regenerate or inspect a robot's motion library.

    icpg motions build [--robot iiwa|panda] [--specs DIR] [--out DIR]
    icpg motions list  [--robot R]

(The biped's gaits belong to the walking experiment: `icpg scenario biped-gaits`.)
"""

from __future__ import annotations

import argparse
import sys

ARM_ROBOTS = ("iiwa", "panda")


def build_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="icpg motions build",
                                     description="regenerate the motion library from the spec files")
    parser.add_argument("--robot", default="iiwa", choices=list(ARM_ROBOTS))
    parser.add_argument("--specs", default=None, help="spec folder (default motions/specs/ROBOT)")
    parser.add_argument("--out", default=None, help="output folder (default motions/library/ROBOT)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    from motions.build import MotionBuildError, build_library

    try:
        report = build_library(args.robot, args.specs, args.out, progress=not args.quiet)
    except (MotionBuildError, ValueError, FileNotFoundError) as exc:
        print(f"icpg motions build: {exc}", file=sys.stderr)
        return 1
    for rec, path in zip(report.records, report.paths):
        if rec["kind"] == "periodic":
            print(f"{rec['name']:<20} periodic  P = {rec['nominal_period']:g} s  harmonics {rec['harmonics']:>2}  "
                  f"fit error {rec['fit_error_mm']:.4f} mm  T_min {rec['t_min']:.3f} s  -> {path}")
        else:
            print(f"{rec['name']:<20} posture                       IK error {rec['fit_error_mm']:.2e} mm"
                  f"              -> {path}")
    for path in report.removed:
        print(f"removed stale {path}")
    print(f"built {len(report.records)} motions for {args.robot} in {report.seconds:.2f} s")
    return 0


def list_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="icpg motions list", description="list the motion library")
    parser.add_argument("--robot", default="iiwa")
    parser.add_argument("--dir", default=None, help="library folder (default motions/library/ROBOT)")
    args = parser.parse_args(argv)
    from motions.library import load_library

    try:
        lib = load_library(args.robot, args.dir)
    except (ValueError, FileNotFoundError) as exc:
        print(f"icpg motions list: {exc}", file=sys.stderr)
        return 1
    for e in lib:
        if e.periodic:
            print(f"{e.name:<20} periodic  P = {e.nominal_period:g} s  T_min = {e.t_min:.3f} s  "
                  f"harmonics {e.harmonics:>2}  fit {e.fit_error_mm:.4f} mm  {e.description}")
        else:
            print(f"{e.name:<20} posture   {e.description}")
    return 0


def main(argv: list[str]) -> int:
    """Dispatch `icpg motions build|list ...`; returns the exit status."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if argv else 2
    sub, rest = argv[0], argv[1:]
    if sub == "build":
        return build_main(rest)
    if sub == "list":
        return list_main(rest)
    print(f"icpg motions: unknown subcommand {sub!r}; valid: build, list", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
