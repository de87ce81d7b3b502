"""The trees a benchmark measures: this one, and with `--before REF` the code of git commit REF
checked out in a temporary `git worktree` for the run (removed afterwards), so old and new are
measured in one run on the same machine."""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def trees(before: str | None) -> Iterator[list[tuple[str, Path]]]:
    """[(label, root)]: ("before (REF)", a worktree of REF) first when `before` is given, then
    ("this tree", the repository)."""
    found: list[tuple[str, Path]] = [("this tree", ROOT)]
    worktree = None
    if before:
        worktree = Path(tempfile.mkdtemp(prefix="icpg-bench-before-")) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(worktree), before],
                       check=True, capture_output=True)
        found.insert(0, (f"before ({before})", worktree))
    try:
        yield found
    finally:
        if worktree is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)],
                           check=False, capture_output=True)
