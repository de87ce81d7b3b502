"""Compare the CSVs of two experiment runs field by field: names equal, numbers equal to a tolerance.

    python scripts/compare_runs.py BEFORE_DIR AFTER_DIR [--tol 1e-12]

Every *.csv under BEFORE_DIR (recursively) must exist under AFTER_DIR with the same header, the same
number of rows, the same text fields and numbers within `tol` (absolute, or relative to the larger
magnitude). Line endings do not matter. Prints one line per file and exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def compare_csv(before: Path, after: Path, tol: float) -> tuple[bool, str]:
    """(same, a one-line description) for two CSV files."""
    with before.open(newline="") as fa, after.open(newline="") as fb:
        rows_a, rows_b = list(csv.reader(fa)), list(csv.reader(fb))
    if rows_a[:1] != rows_b[:1]:
        return False, f"headers differ: {rows_a[:1]} vs {rows_b[:1]}"
    if len(rows_a) != len(rows_b):
        return False, f"{len(rows_a) - 1} rows vs {len(rows_b) - 1}"
    worst = 0.0
    for i, (ra, rb) in enumerate(zip(rows_a[1:], rows_b[1:]), start=1):
        if len(ra) != len(rb):
            return False, f"row {i}: {len(ra)} fields vs {len(rb)}"
        for j, (a, b) in enumerate(zip(ra, rb)):
            if a == b:
                continue
            x, y = _number(a), _number(b)
            if x is None or y is None:
                return False, f"row {i} column {rows_a[0][j]}: {a!r} vs {b!r}"
            d = abs(x - y) / max(1.0, abs(x), abs(y))
            if not d <= tol and not (math.isnan(x) and math.isnan(y)):
                return False, f"row {i} column {rows_a[0][j]}: {a} vs {b}"
            worst = max(worst, d)
    return True, f"{len(rows_a) - 1} rows, largest difference {worst:.3g}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--tol", type=float, default=1e-12)
    args = parser.parse_args(argv)
    before, after = Path(args.before), Path(args.after)
    files = sorted(before.rglob("*.csv"))
    if not files:
        print(f"no CSV files under {before}", file=sys.stderr)
        return 2
    ok = True
    for path in files:
        rel = path.relative_to(before)
        other = after / rel
        if not other.exists():
            print(f"MISSING {rel}")
            ok = False
            continue
        same, text = compare_csv(path, other, args.tol)
        print(f"{'same' if same else 'DIFFERENT'} {rel}: {text}")
        ok &= same
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
