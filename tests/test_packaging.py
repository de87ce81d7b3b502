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
    for rel in ["pyproject.toml", "README.md", *_repo_files(_package_dirs())]:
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
    assert by_kind["CMD"][-1] == '["icpg", "serve", "--host", "0.0.0.0", "--console-host", "0.0.0.0"]'
    installs = " ".join(by_kind["RUN"])
    # one plain install of the project (no second, --no-deps list), from the wheelhouse if given
    assert "PIP_NO_INDEX=1" in installs and "--no-deps" not in installs
    assert re.findall(r"pip install [^;]*", installs) == ["pip install --quiet /tmp/src"]
    # numba's cache is compiled at build time by the service itself, for any x86-64 CPU
    env = " ".join(by_kind["ENV"])
    assert "NUMBA_CPU_NAME=generic" in env and "NUMBA_CACHE_DIR=" in env
    assert "icpg serve --host 127.0.0.1" in installs and ".nbi" in installs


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
    needed = ["pyproject.toml", "README.md", "wheelhouse/x.whl",
              *[f for f in _repo_files(_package_dirs())]]
    kept_out = [p for p in needed if _ignored(p, patterns)]
    assert not kept_out, f".dockerignore excludes files the image build needs: {kept_out[:10]}"
    for heavy in (".git/HEAD", ".venv/bin/python", "cpg/__pycache__/x.pyc", "tests/test_x.py"):
        assert _ignored(heavy, patterns), f"{heavy} would be sent to the image build"


def test_wheelhouse_requirements_are_pyprojects() -> None:
    assert build_wheelhouse.requirements(REPO) == (PYPROJECT["build-system"]["requires"]
                                                   + PYPROJECT["project"]["dependencies"])


def test_makefile_is_one_plain_install() -> None:
    """`make` installs the project as any user would: pip with the extras the README promises,
    nothing beside it, and reinstalls when pyproject.toml changes."""
    makefile = (REPO / "Makefile").read_text()
    recipe = [line for line in makefile.splitlines() if line.startswith("\t")]
    installs = [m for line in recipe for m in re.findall(r"pip install [^\n]*", line)]
    assert installs == ["pip install --quiet --upgrade pip",
                        "pip install --quiet -e " + shlex.quote(".[test,bench]")], installs
    assert re.search(r"^\$\(STAMP\): pyproject\.toml$", makefile, re.M)


def test_nothing_needs_yourdfpy_or_a_second_requirements_list() -> None:
    """`pip install .` is the whole product: no requirements file beside pyproject.toml, and no
    module of the packages imports a library pyproject.toml does not declare (yourdfpy was one)."""
    assert not list(REPO.glob("requirements*.txt"))
    names = " ".join(PYPROJECT["project"]["dependencies"]).lower()
    assert "yourdfpy" not in names
    sources = [REPO / f for f in _repo_files(_package_dirs()) if f.endswith(".py")]
    importing = [str(p.relative_to(REPO)) for p in sources
                 if re.search(r"^\s*(import|from)\s+yourdfpy\b", p.read_text(), re.M)]
    assert not importing, f"modules importing yourdfpy: {importing}"


def test_ci_runs_the_three_tiers_and_they_split_the_suite() -> None:
    """No check is dropped between the tiers: `make test` selects every test but the `long` and
    `install` ones, `make test-long` the long ones, `make test-install` the installs, and
    `.ci/run` runs all three, the suite first."""
    makefile = (REPO / "Makefile").read_text()
    rule = {name: body for name, body in re.findall(r"^([\w-]+): \$\(STAMP\)\n((?:\t.*\n)+)",
                                                    makefile, re.M)}
    assert '-m "not install and not long"' in rule["test"], rule["test"]
    assert '-m "long and not install"' in rule["test-long"], rule["test-long"]
    assert "-m install" in rule["test-install"], rule["test-install"]
    ci = (REPO / ".ci" / "run").read_text()
    calls = re.findall(r"^run_tier ([\w-]+)$", ci, re.M)
    assert calls == ["test", "test-long", "test-install"], calls
