"""`icpg scenario NAME -o DIR`: run one of the paper's experiments and write CSV + figures.

    icpg scenario rehab -o DIR [--payload KG] [--no-figures] [--quiet]
    icpg scenario biped -o DIR ...          (experiments.biped.scenario)
    icpg scenario biped-modes -o DIR ...    (experiments.biped.scenario)
    icpg scenario biped-gaits [--out DIR] [--list]   (experiments.biped.build)
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time

SCENARIOS = {
    "rehab": "passive rehabilitation on the KUKA iiwa (paper's timeline, 120 s)",
    "biped": "seven-link biped walking (paper's timeline, 70 s)",
    "biped-modes": "biped AS vs AOS comparison from standing",
    "biped-gaits": "design the biped's five ZMP gaits and the standing posture (--list: show them)",
}


def _usage() -> str:
    lines = ["usage: icpg scenario NAME -o DIR [options]", "", "scenarios:"]
    lines += [f"  {name:<12} {text}" for name, text in SCENARIOS.items()]
    return "\n".join(lines)


def rehab_main(argv: list[str]) -> int:
    """`icpg scenario rehab`: run, check, write DIR/rehab.csv and the PNG figures. Exit 1 if a check fails."""
    from experiments.rehab import DEFAULT_PAYLOAD_KG

    parser = argparse.ArgumentParser(prog="icpg scenario rehab", description=SCENARIOS["rehab"])
    parser.add_argument("-o", "--out", required=True, help="output folder (created if missing)")
    parser.add_argument("--payload", type=float, default=DEFAULT_PAYLOAD_KG,
                        help=f"unmodelled payload at the end effector in kg (default {DEFAULT_PAYLOAD_KG})")
    parser.add_argument("--timeline", choices=["paper", "short"], default="paper",
                        help="paper: the paper's 120 s timeline (default); short: an 80 s version for quick checks")
    parser.add_argument("--no-figures", action="store_true", help="write the CSV only")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.payload < 0:
        parser.error(f"--payload is {args.payload}; it must be >= 0 kg")

    from experiments.rehab import TIMELINES, check_rehab, run_rehab, write_csv

    start = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    run = run_rehab(TIMELINES[args.timeline], payload_mass=args.payload, progress=not args.quiet)
    report = check_rehab(run)
    csv_path = os.path.join(args.out, "rehab.csv")
    write_csv(run, csv_path)
    written = [csv_path]
    if not args.no_figures:
        from experiments.rehab_figures import write_figures

        written += write_figures(run, args.out)
    for line in report.lines():
        print(line)
    for p in written:
        print(f"wrote {p}")
    print(f"total wall time {time.perf_counter() - start:.2f} s")
    return 0 if report.passed else 1


def main(argv: list[str]) -> int:
    """Dispatch `icpg scenario NAME ...`; returns the exit status."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name == "rehab":
        return rehab_main(rest)
    if name in ("biped", "biped-modes"):
        module = importlib.import_module("experiments.biped.scenario")
        return int(module.main([name, *rest]) or 0)
    if name == "biped-gaits":
        module = importlib.import_module("experiments.biped.build")
        if "--list" in rest:
            return int(module.list_main([a for a in rest if a != "--list"]) or 0)
        return int(module.main(rest) or 0)
    print(f"icpg scenario: unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIOS)}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
