"""`icpg simulate SCENARIO.json -o OUT.csv`: run a scenario file, write the sampled outputs."""

from __future__ import annotations

import argparse
import sys
import time


def _prepare_numba() -> None:
    """Start numba (its import and its CPU target) without scipy. numba imports scipy for a version
    check when it is imported, and scipy.linalg (about 0.2 s of this command's 1 s) the first
    time a process uses its CPU target, only to see whether BLAS is there for np.dot and
    np.linalg; the kernel uses neither (its one linear solve is written out:
    cpg.kernel.steps._solve), and nothing `icpg simulate` runs uses scipy. So, in a fresh process
    only, scipy is marked missing while numba starts and unmarked at once: it stays importable,
    and numba compiles no BLAS call in this process (the kernel has none)."""
    if "numba" in sys.modules or "scipy" in sys.modules:
        return   # numba (or scipy) already in use here: leave both as they are
    sys.modules["scipy"] = None      # `import scipy...` raises ImportError at once
    try:
        from numba.core.registry import cpu_target

        cpu_target.target_context.refresh()   # what loading the kernel from the cache needs
    finally:
        if "scipy" in sys.modules and sys.modules["scipy"] is None:
            del sys.modules["scipy"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="icpg simulate", description=__doc__.split(":")[1].strip())
    parser.add_argument("scenario", help="scenario JSON file (see docs/scenarios.md)")
    parser.add_argument("-o", "--output", required=True, help="CSV to write ('-' for standard output)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no summary line on standard error")
    args = parser.parse_args(argv)

    _prepare_numba()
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
