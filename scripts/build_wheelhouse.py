#!/usr/bin/env python3
"""Download every wheel the icpg image needs into one folder, for an air-gapped image build.

    python3 scripts/build_wheelhouse.py --debs wheelhouse/
    docker build --build-arg WHEELHOUSE=wheelhouse -t icpg .      # no network needed now

It reads the requirements from pyproject.toml ([build-system].requires and
[project].dependencies: the image runs a plain `pip install .`) and runs
`pip download --only-binary=:all:` for CPython 3.11 on manylinux x86_64 by default (what
python:3.11-slim runs), so the image never compiles anything and needs no compiler.
Run it on any machine that reaches a package index (or a mirror pip is configured for), then
carry the folder to the build host. Existing files are kept, so a second run only fetches what
changed. Prints the folder's file count and size.

With --debs it also puts the Debian packages the image needs beyond python:3.11-slim (the
Dockerfile's SYSTEM_PACKAGES, i.e. libgomp1 for Pinocchio) into FOLDER/debs with
`apt-get download`, plus a RELEASE file naming this machine's Debian release: run it on a
machine of the same Debian release as the base image (the Dockerfile refuses a mismatch).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def requirements(repo: Path = REPO) -> list[str]:
    """Every requirement the image's `pip install .` resolves: build system, then dependencies."""
    project = tomllib.loads((repo / "pyproject.toml").read_text())
    return list(project["build-system"]["requires"]) + list(project["project"]["dependencies"])


def system_packages(repo: Path = REPO) -> list[str]:
    """The Dockerfile's `ARG SYSTEM_PACKAGES="..."` default, as a list of Debian package names."""
    match = re.search(r'^ARG SYSTEM_PACKAGES="([^"]*)"', (repo / "Dockerfile").read_text(), re.M)
    if match is None:
        raise RuntimeError("Dockerfile has no ARG SYSTEM_PACKAGES=\"...\" line")
    return match.group(1).split()


def debian_release() -> str:
    """VERSION_CODENAME of this machine (e.g. bookworm)."""
    text = Path("/etc/os-release").read_text()
    match = re.search(r"^VERSION_CODENAME=\"?([a-z]+)", text, re.M)
    if match is None:
        raise RuntimeError("/etc/os-release names no VERSION_CODENAME: --debs needs a Debian machine")
    return match.group(1)


def download_debs(dest: Path, log=print) -> list[str]:
    """`apt-get download` the Dockerfile's SYSTEM_PACKAGES into DEST/debs (replacing it)."""
    if shutil.which("apt-get") is None:
        raise RuntimeError("--debs needs apt-get (a Debian machine of the base image's release)")
    debs = dest / "debs"
    shutil.rmtree(debs, ignore_errors=True)
    debs.mkdir(parents=True)
    packages = system_packages()
    proc = subprocess.run(["apt-get", "download", *packages], cwd=debs, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"apt-get download {' '.join(packages)} failed (run apt-get update "
                           f"first?):\n{proc.stdout[-2000:]}")
    (debs / "RELEASE").write_text(debian_release() + "\n")
    return sorted(p.name for p in debs.glob("*.deb"))


def download(dest: Path, *, python_version: str = "3.11", platform: str | None = None,
             pip: list[str] | None = None, log=print) -> None:
    """`pip download` the image's wheels into DEST (created if missing)."""
    dest.mkdir(parents=True, exist_ok=True)
    pip = pip or [sys.executable, "-m", "pip"]
    target = ["--only-binary=:all:", "--python-version", python_version]
    if platform:
        target += ["--platform", platform]
    with tempfile.TemporaryDirectory() as tmp:
        reqs = Path(tmp) / "requirements.txt"
        reqs.write_text("\n".join(requirements()) + "\n")
        cmd = [*pip, "download", "--quiet", "--disable-pip-version-check", "--dest", str(dest),
               *target, "-r", str(reqs)]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if proc.returncode != 0:
            noise = "is neither a file nor a directory"   # this machine's mirror config
            lines = [ln for ln in proc.stdout.splitlines() if noise not in ln]
            raise RuntimeError(f"pip download failed ({proc.returncode}):\n" + "\n".join(lines[-40:]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dest", type=Path, help="folder to fill with wheels, e.g. wheelhouse/")
    parser.add_argument("--debs", action="store_true",
                        help="also fetch the Dockerfile's SYSTEM_PACKAGES as .debs into DEST/debs")
    parser.add_argument("--python-version", default="3.11", help="target CPython (default 3.11)")
    parser.add_argument("--platform", default=None,
                        help="pip platform tag, e.g. manylinux2014_x86_64 or manylinux2014_aarch64 "
                             "(default: this machine's)")
    args = parser.parse_args(argv)
    start = time.monotonic()
    download(args.dest, python_version=args.python_version, platform=args.platform)
    if args.debs:
        print(f"debs for Debian {debian_release()}: {', '.join(download_debs(args.dest))}")
    wheels = sorted(args.dest.glob("*.whl"))
    size = sum(p.stat().st_size for p in wheels)
    print(f"wheelhouse {args.dest}: {len(wheels)} wheels, {size / 2**20:.0f} MiB "
          f"({time.monotonic() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
