"""The house: cpg at the ground, motions above it, the service and the experiments beside each other
on it, the console on the service, and icpg (the front door) above them all; no import from a
lower package to a higher one (read from every module's import statements, lazy imports inside
functions included)."""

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
    # the front door at the top: the CLI dispatcher, the client, and `icpg serve` (icpg/serve.py),
    # the one composition root that builds the service and starts the console beside it
    "icpg": {"cpg", "motions", "experiments", "server", "web"},
}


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
        bad = imported_packages(path) - ALLOWED[package] - {package}
        if bad:
            wrong[rel] = sorted(bad)
    assert not wrong, f"{package} may import only {sorted(ALLOWED[package])}: {wrong}"


def test_nothing_in_the_service_imports_its_console():
    wrong = sorted(str(p.relative_to(REPO)) for p in (REPO / "server").rglob("*.py")
                   if "web" in imported_packages(p))
    assert not wrong, f"server must not import web (icpg/serve.py composes them): {wrong}"


def test_the_scanner_sees_lazy_and_dynamic_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import numpy\ndef f():\n    from server.app import x\n    importlib.import_module('experiments.cli')\n")
    assert imported_packages(src) == {"server", "experiments"}
