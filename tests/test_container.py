"""Container smoke test: build the Dockerfile with podman, run the image, check it from the host.

Runs scripts/container_smoke.py's `smoke()` (see that file for the steps): a private podman
store in a temp dir, a LOCAL STAND-IN for python:3.11-slim made with debootstrap (cached between
runs), an air-gapped `podman build --pull=never --network none --build-arg WHEELHOUSE=...`,
then /api/health (reporting a running loop within 10 s of `podman run`: numba's cache is
compiled into the image), one /ws/reference frame and the console page from the host, the
image's own HEALTHCHECK, and everything removed by id. Prints the image's size. About 2-4 minutes on 2 cores (the image build is
most of it); marked `container` and `slow`. Skipped where podman/runc/debootstrap or root are
missing, except under CI=true, where that is a failure: CI installs them (.ci/run).
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
container_smoke = importlib.import_module("container_smoke")

pytestmark = [pytest.mark.container, pytest.mark.install, pytest.mark.slow, pytest.mark.timeout(1800)]


def test_image_builds_air_gapped_runs_and_answers_from_the_host(capsys: pytest.CaptureFixture) -> None:
    reason = container_smoke.missing_tools()
    if reason:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the container smoke test, but {reason}")
        pytest.skip(reason)

    report = container_smoke.smoke()

    with capsys.disabled():
        print("\n[container] " + "; ".join(f"{name}: {seconds:.1f} s"
                                           for name, seconds in report.timings.items()))
        print(f"[container] image size {report.image_bytes / 1e6:.0f} MB; served /api/health "
              f"{report.serve_after_s:.1f} s after podman run")
        print(f"[container] {report.lines[-1]}")
    assert report.base_is_standin, "the base image should be the labelled local stand-in"
    assert report.health["loop_alive"] is True
    assert report.serve_after_s is not None and report.serve_after_s <= container_smoke.SERVE_WITHIN_S
    assert report.image_bytes > 0
    assert report.frame["seq"] >= 0 and len(report.frame["q"]) == len(report.frame["dq"]) > 0
    assert report.console_bytes > 0
    assert report.cleanup_problems == []
    assert report.sandbox_root is not None and not report.sandbox_root.exists()
