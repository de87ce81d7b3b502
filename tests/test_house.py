"""The house rules a reviewer would otherwise check by hand: small modules (no package file over
400 lines) and typed seams (at most 10 `typing.Any` in `server/` and `web/`, each on a line that
says why); and the number of Hypothesis examples set by the profiles, not by each test."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("cpg", "motions", "experiments", "server", "web", "icpg")
MAX_LINES = 400
MAX_ANY = 10


def package_files() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (REPO / package).rglob("*.py"))


def any_uses(path: Path) -> list[int]:
    """Line numbers where `Any` (bare or `typing.Any`) is used outside an import statement."""
    tree = ast.parse(path.read_text(), str(path))
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id == "Any":
            lines.append(node.lineno)
        elif isinstance(node, ast.Attribute) and node.attr == "Any":
            lines.append(node.lineno)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value == "Any":
            lines.append(node.lineno)   # a string annotation
    return sorted(lines)


def test_no_package_file_is_over_400_lines():
    long = {str(p.relative_to(REPO)): n for p in package_files()
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"split these by job (at most {MAX_LINES} lines a file): {long}"


def test_any_is_rare_and_justified():
    uses = {}
    for package in ("server", "web"):
        for path in sorted((REPO / package).rglob("*.py")):
            text = path.read_text().splitlines()
            for line in any_uses(path):
                uses[f"{path.relative_to(REPO)}:{line}"] = text[line - 1].strip()
    assert len(uses) <= MAX_ANY, f"{len(uses)} uses of Any in server/ + web/ (at most {MAX_ANY}): {uses}"
    unexplained = {where: code for where, code in uses.items() if "#" not in code}
    assert not unexplained, f"each Any says why in a comment on its line: {unexplained}"


def test_the_counters_see_what_they_claim(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from typing import Any\nimport typing\nx: Any = 1\ny: 'Any' = 2\n"
                   "def f(a: typing.Any) -> list[Any]: ...\n")
    assert any_uses(src) == [3, 4, 5, 5]


def example_counts(path: Path) -> list[int]:
    """Line numbers where a call passes `max_examples=`: a test that picks its own number of
    Hypothesis examples escapes the profiles (tests/conftest.py) that CI and `make test-fast` set."""
    tree = ast.parse(path.read_text(), str(path))
    return sorted(node.lineno for node in ast.walk(tree) if isinstance(node, ast.Call)
                  for keyword in node.keywords if keyword.arg == "max_examples")


def test_the_number_of_examples_is_the_profiles():
    own = {str(p.relative_to(REPO)): lines for p in sorted((REPO / "tests").glob("*.py"))
           if p.name != "conftest.py" and (lines := example_counts(p))}
    assert not own, f"set the number of examples in a profile (tests/conftest.py), not here: {own}"


def test_the_example_counter_sees_what_it_claims(tmp_path):
    src = tmp_path / "t.py"
    src.write_text("from hypothesis import settings\n@settings(deadline=None)\ndef a(): ...\n"
                   "@settings(max_examples=3)\ndef b(): ...\n")
    assert example_counts(src) == [4]
