"""The house: cpg at the ground, motions above it, the service and the experiments beside each other
on top; no import from a lower package to a higher one (read from every module's import
statements, lazy imports inside functions included)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OURS = {"cpg", "motions", "experiments", "server", "web", "icpg"}
#: package -> the project packages it may import
ALLOWED = {
    "cpg": set(),
    "motions": {"cpg"},
    "experiments": {"cpg", "motions"},
    "server": {"cpg", "motions"},
    "web": {"cpg", "motions", "server"},
}

#: the one composition root: `icpg serve` (server/cli.py) starts the console next to the service
COMPOSITION = {"server/cli.py": {"web"}}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                found.add(node.args[0].value.split(".")[0])
    return found & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_no_import_goes_down_to_up(package):
    wrong = {}
    for path in sorted((REPO / package).rglob("*.py")):
        rel = str(path.relative_to(REPO))
        bad = imported_packages(path) - ALLOWED[package] - {package} - COMPOSITION.get(rel, set())
        if bad:
            wrong[rel] = sorted(bad)
    assert not wrong, f"{package} may import only {sorted(ALLOWED[package])}: {wrong}"


def test_the_scanner_sees_lazy_and_dynamic_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import numpy\ndef f():\n    from server.app import x\n    importlib.import_module('experiments.cli')\n")
    assert imported_packages(src) == {"server", "experiments"}
