"""The numba internals `cpg/numba_hooks.py` relies on, checked by name, so a numba release that
changes them fails here instead of as a slower kernel or a slower `icpg simulate`: the version
range in pyproject.toml has an upper bound holding the installed numba; `_nrt` is still a
compile option (and a function compiled with it runs); the CPU target's context still has
`refresh`, and starting it without scipy leaves numba without BLAS and scipy importable."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numba
import numpy as np
from numba.core.cpu import CPUTargetOptions
from packaging.requirements import Requirement
from packaging.version import Version

from cpg.numba_hooks import NO_REFCOUNT

REPO = Path(__file__).resolve().parents[1]


def test_the_numba_range_is_bounded_and_holds_the_installed_version():
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (line,) = [d for d in deps if Requirement(d).name == "numba"]
    spec = Requirement(line).specifier
    assert any(s.operator in ("<", "<=", "==", "~=") for s in spec), \
        f"pin an upper bound on numba ({spec}): cpg.numba_hooks uses its internals"
    assert Version(numba.__version__) in spec, \
        f"numba {numba.__version__} is outside {spec}: check this file's tests, then move the bound"


def test_the_no_refcount_option_is_a_compile_option_numba_honours():
    assert list(NO_REFCOUNT) == ["_nrt"] and hasattr(CPUTargetOptions, "_nrt")

    @numba.njit(**NO_REFCOUNT)
    def add_into(a, b, out):
        for i in range(a.shape[0]):
            out[i] = a[i] + b[i]

    out = np.zeros(3)
    add_into(np.arange(3.0), np.ones(3), out)
    assert out.tolist() == [1.0, 2.0, 3.0]
    assert add_into.targetoptions.get("_nrt") is False


def test_the_cpu_target_starts_without_scipy_and_scipy_stays_importable():
    code = ("import sys; from cpg.numba_hooks import start_without_scipy; start_without_scipy(); "
            "loaded = 'scipy' in sys.modules; from numba.core.registry import cpu_target; "
            "from numba.np import arraymath; import scipy.linalg; "
            "print(loaded, arraymath._HAVE_BLAS, hasattr(cpu_target.target_context, 'refresh') "
            "and hasattr(cpu_target.typing_context, 'refresh'))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", "False", "True"]
