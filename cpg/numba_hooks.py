"""The places the kernel relies on numba beyond its documented API, kept here (numba's range
is pinned in pyproject.toml and `tests/test_numba_hooks.py` fails when numba changes them):

- `NO_REFCOUNT`: the `_nrt=False` option of `numba.njit` (`numba.core.cpu.CPUTargetOptions`),
  which compiles a function without numba's reference counting. The kernel allocates nothing
  (its scratch arrays are the `cpg.kernel.Data` passed in), so the count numba takes on every
  row view and every array passed down is pure cost: about 0.35 us of a 2.3 us 7-joint step. A
  kernel function that allocated would fail to compile, not misbehave.
- `start_without_scipy`: numba imports scipy when its CPU target first starts, only to see
  whether BLAS is there for np.dot and np.linalg (about 0.2 s of the 1 s an `icpg simulate`
  process takes). The kernel calls neither (its one linear solve is written out), so a fresh
  process may start numba's CPU target (`numba.core.registry.cpu_target.target_context
  .refresh()`) with scipy marked missing, and unmark it at once: scipy stays importable.
- `refresh_cpu_target`: the one-time part of a first load from numba's cache (its typing and
  target registries, about 0.3 s of extension-module imports holding the GIL for tens of ms at a
  time), done up front so that a later load in a thread beside the loop is short
  (`cpg.backend.prepare_loading`).
"""

from __future__ import annotations

import sys

#: `numba.njit(**NO_REFCOUNT)`: compiled without reference counting (see the module docstring)
NO_REFCOUNT: dict[str, bool] = {"_nrt": False}


def start_without_scipy() -> None:
    """Start numba's CPU target without importing scipy, in a process that has imported neither
    (otherwise it does nothing). Afterwards scipy imports as usual."""
    if "numba" in sys.modules or "scipy" in sys.modules:
        return
    sys.modules["scipy"] = None      # type: ignore[assignment]  # `import scipy` fails at once
    try:
        refresh_cpu_target(typing=False)      # what loading the kernel from the cache needs
    finally:
        if "scipy" in sys.modules and sys.modules["scipy"] is None:
            del sys.modules["scipy"]


def refresh_cpu_target(*, typing: bool = True) -> None:
    """Refresh numba's CPU target registries now: its target context, and with `typing` its
    typing context too (see the module docstring)."""
    from numba.core.registry import cpu_target

    if typing:
        cpu_target.typing_context.refresh()
    cpu_target.target_context.refresh()
