"""Packaging: pyproject metadata, what the wheel carries, the console script, the Dockerfile contract.

Cheap (one `pip wheel --no-deps` of the project, ~5-15 s); the fresh-clone check runs this
module inside a new clone, so it must never start the clone or container tests itself.
"""

from __future__ import annotations

import fnmatch
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
sys.path.insert(0, str(REPO / "scripts"))
import build_wheelhouse  # noqa: E402

# a requirement with a lower bound: "name[extras]>=1.2" (optionally with more specifiers)
LOWER_BOUNDED = re.compile(r"^[A-Za-z0-9_.\-]+(\[[A-Za-z0-9_,\-]+\])?\s*(>=|==|~=)\s*[0-9]")


def _requirement_lists() -> dict[str, list[str]]:
    lists = {"dependencies": PYPROJECT["project"]["dependencies"]}
    for extra, reqs in PYPROJECT["project"].get("optional-dependencies", {}).items():
        lists[f"optional-dependencies.{extra}"] = reqs
    _, no_deps = build_wheelhouse.requirements(REPO)
    lists["requirements-nodeps.txt"] = no_deps
    return lists


def test_pyproject_declares_python_extras_and_console_script() -> None:
    project = PYPROJECT["project"]
    assert project["requires-python"] == ">=3.11"
    assert {"test", "bench"} <= set(project["optional-dependencies"])
    assert project["scripts"] == {"icpg": "icpg.cli:main"}
    assert isinstance(project["license"], str), "license must be an SPDX string (setuptools>=77)"


@pytest.mark.parametrize("where", sorted(_requirement_lists()))
def test_every_requirement_has_a_lower_bound(where: str) -> None:
    reqs = _requirement_lists()[where]
    assert reqs, f"{where} is empty"
    unbounded = [r for r in reqs if not LOWER_BOUNDED.match(r.split(";")[0].strip())]
    assert not unbounded, f"{where}: requirements without a lower bound: {unbounded}"


def _package_dirs() -> list[str]:
    patterns = PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]
    return sorted({p.rstrip("*").rstrip(".") for p in patterns})


def _repo_files(under: list[str]) -> list[str]:
    listed = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard", "--", *under],
                            check=True, stdout=subprocess.PIPE).stdout.decode()
    files = []
    for rel in filter(None, listed.split("\0")):
        if "__pycache__" in rel or rel.endswith(".pyc") or not (REPO / rel).is_file():
            continue
        files.append(rel)
    return sorted(files)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    """The project's wheel, built from a clean copy of its files (never from the work tree, whose
    stale build/ folder setuptools would reuse, and which other processes may be writing)."""
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("wheel")
    for rel in ["pyproject.toml", "README.md", "requirements-nodeps.txt", *_repo_files(_package_dirs())]:
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, src / rel)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                           "--disable-pip-version-check", "-w", str(out), str(src)],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:]
    (path,) = out.glob("icpg-*.whl")
    return zipfile.ZipFile(path)


def test_wheel_carries_every_file_of_the_packages(wheel: zipfile.ZipFile) -> None:
    """Each tracked file under a package folder (code, motion library JSON, specs, static web
    files; not Markdown notes) is in the wheel, so an installed copy (the Docker image) has what a checkout has."""
    in_wheel = set(wheel.namelist())
    # notes for developers (README.md beside the code) are not needed by an installed copy
    files = [f for f in _repo_files(_package_dirs()) if not f.endswith((".md", ".rst"))]
    assert any(f.endswith(".json") for f in files), "expected the motion library's JSON files"
    missing = [f for f in files if f not in in_wheel]
    assert not missing, ("files missing from the wheel (add them to "
                         f"[tool.setuptools.package-data]): {missing}")


def test_wheel_declares_the_icpg_console_script(wheel: zipfile.ZipFile) -> None:
    (entry_points,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = wheel.read(entry_points).decode()
    assert re.search(r"^\[console_scripts\]\s*\nicpg = icpg\.cli:main$", text, re.M), text


def test_installed_console_script_lists_every_command() -> None:
    from icpg.cli import COMMANDS

    script = Path(sys.executable).parent / "icpg"
    assert script.exists(), f"no icpg console script beside {sys.executable}; run `make venv`"
    proc = subprocess.run([str(script), "--help"], stdout=subprocess.PIPE, text=True, timeout=60)
    assert proc.returncode == 0
    for name in COMMANDS:
        assert re.search(rf"^\s+{name}\s", proc.stdout, re.M), f"{name} not in:\n{proc.stdout}"


# ---------------------------------------------------------------- Dockerfile / .dockerignore
def _dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, continuation lines joined, comments dropped."""
    text = (REPO / "Dockerfile").read_text()
    lines, current = [], ""
    for raw in text.splitlines():
        stripped = raw.strip()
        if stripped.startswith("#") or (not stripped and not current):
            continue
        if stripped.endswith("\\"):
            current += stripped[:-1] + " "
            continue
        current += stripped
        if current:
            keyword, _, rest = current.partition(" ")
            lines.append((keyword.upper(), rest.strip()))
        current = ""
    return lines


def test_dockerfile_contract() -> None:
    instructions = _dockerfile_instructions()
    by_kind: dict[str, list[str]] = {}
    for keyword, rest in instructions:
        by_kind.setdefault(keyword, []).append(rest)
    assert by_kind["FROM"] == ["python:3.11-slim"]
    assert any(arg.split("=")[0] == "WHEELHOUSE" for arg in by_kind["ARG"])
    user = by_kind["USER"][-1]
    assert user not in ("root", "0") and not user.startswith("0:")
    assert sorted(" ".join(by_kind["EXPOSE"]).split()) == ["8000", "8080"]
    (healthcheck,) = by_kind["HEALTHCHECK"]
    assert "/api/health" in healthcheck and "ICPG_PORT" in healthcheck
    assert by_kind["CMD"][-1] == '["icpg", "serve", "--host", "0.0.0.0"]'
    installs = " ".join(by_kind["RUN"])
    assert "requirements-nodeps.txt" in installs and "PIP_NO_INDEX=1" in installs


def test_dockerfile_system_packages_parse() -> None:
    assert build_wheelhouse.system_packages(REPO) == ["libgomp1"]


def _ignored(path: str, patterns: list[str]) -> bool:
    parts = path.split("/")
    candidates = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    for pattern in patterns:
        pattern = pattern.rstrip("/")
        for candidate in candidates:
            if fnmatch.fnmatchcase(candidate, pattern):
                return True
            if pattern.startswith("**/") and fnmatch.fnmatchcase(candidate.split("/")[-1], pattern[3:]):
                return True
    return False


def test_dockerignore_keeps_what_the_build_needs() -> None:
    patterns = [ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines()
                if ln.strip() and not ln.strip().startswith("#")]
    assert not any(p.startswith("!") for p in patterns), "negations are not handled by this test"
    needed = ["pyproject.toml", "README.md", "requirements-nodeps.txt", "wheelhouse/x.whl",
              *[f for f in _repo_files(_package_dirs())]]
    kept_out = [p for p in needed if _ignored(p, patterns)]
    assert not kept_out, f".dockerignore excludes files the image build needs: {kept_out[:10]}"
    for heavy in (".git/HEAD", ".venv/bin/python", "cpg/__pycache__/x.pyc", "tests/test_x.py"):
        assert _ignored(heavy, patterns), f"{heavy} would be sent to the image build"


def test_wheelhouse_requirements_cover_pyproject() -> None:
    with_deps, no_deps = build_wheelhouse.requirements(REPO)
    assert set(PYPROJECT["project"]["dependencies"]) <= set(with_deps)
    assert set(PYPROJECT["build-system"]["requires"]) <= set(with_deps)
    assert no_deps and all(LOWER_BOUNDED.match(r) for r in no_deps)
    makefile = (REPO / "Makefile").read_text()
    assert "--no-deps -r requirements-nodeps.txt" in makefile
    # the Makefile installs exactly the extras the README promises
    assert re.search(r"pip install .*-e " + re.escape(shlex.quote(".[test,bench]")), makefile)
