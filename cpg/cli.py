"""`icpg simulate SCENARIO.json -o OUT.csv`: run a scenario file, write the sampled outputs."""

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="icpg simulate", description=__doc__.split(":")[1].strip())
    parser.add_argument("scenario", help="scenario JSON file (see docs/scenarios.md)")
    parser.add_argument("-o", "--output", required=True, help="CSV to write ('-' for standard output)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no summary line on standard error")
    args = parser.parse_args(argv)

    from cpg.numba_hooks import start_without_scipy

    start_without_scipy()              # about 0.2 s of this command's start-up
    from cpg.errors import CPGError
    from cpg.scenario import load_scenario, simulate

    start = time.perf_counter()
    try:
        result = simulate(load_scenario(args.scenario))
    except CPGError as exc:
        print(f"icpg simulate: error: {exc}", file=sys.stderr)
        return 2
    if args.output == "-":
        sys.stdout.write(result.to_csv())
    else:
        result.to_csv(args.output)
    if not args.quiet:
        modes = ", ".join(sorted({m for m in result.psi_modes if m})) or "n/a"
        print(f"icpg simulate: {result.t.shape[0]} rows, {result.t[-1]:g} s simulated in "
              f"{time.perf_counter() - start:.3f} s (psi: {modes}) -> {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
