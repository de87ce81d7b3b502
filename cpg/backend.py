"""Which implementation of the kernel (`cpg.kernel`) the oscillators call, and numba's cache of it.

Two implementations of the same kernel, one source:

- `COMPILED`: the numba functions. Each is compiled on its first call (about 12 s for all of them
  on a 2-core host) or loaded from numba's cache (about 0.35 s): `cache=True`, in NUMBA_CACHE_DIR
  or in the `__pycache__` folders beside `cpg/kernel`. A 7-joint step takes about 2 us.
- `interpreted()`: the very same functions run by Python (each numba function's `py_func`,
  re-linked so that its calls go to the interpreted versions too): nothing to compile, the same
  arithmetic in the same order (the results agree with the compiled ones to rounding), and a step
  takes 0.3 ms (a posture being reached) to 0.9 ms (a blend, 13 harmonics), 5 us for a posture
  already reached (`_resting`): it fits in a 1 ms loop period while the compiled kernel is not
  ready yet.

The oscillators read `active` when they are built (`use` changes it for the ones built next) and
call the kernel of `_Oscillator.use_kernel`; a swap between the two is exact, since the state (x,
k, aux) and the packed arrays are the oscillator's and stay where they are.

`python -m cpg.backend` (`icpg warm-up`) compiles the kernel into numba's cache ahead of a first
start, with a progress line.
"""

from __future__ import annotations

import functools
import importlib
import math
import pkgutil
import sys
import time
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np

from cpg import kernel
from cpg.status import NONFINITE, OK


class Kernel(NamedTuple):
    """The four kernel entry points an oscillator calls (signatures as in `cpg.kernel`)."""

    name: str                 # "compiled" or "interpreted"
    rhs: Callable             # rhs(x, params, coef, scal, trig, out, aux) -> status
    robust_step: Callable     # robust_step(x, k, aux, dt, params, ..., jac) -> status
    advance: Callable         # advance(x, k, aux, dt, steps, ..., row0) -> (done, rows, status)
    outputs: Callable         # outputs(x, k, aux, params, scal, out)


COMPILED = Kernel("compiled", kernel.rhs, kernel.robust_step, kernel.advance, kernel.outputs)
#: The kernel that oscillators built from now on call (`use` to change it).
active: Kernel = COMPILED


def use(chosen: Kernel) -> None:
    """Make `chosen` the kernel of the oscillators built from now on (not of existing ones)."""
    global active
    active = chosen


# ---------------------------------------------------------------------------- interpreted kernel
def _guarded_rhs(fn: Callable) -> Callable:
    # numba (error_model="numpy") turns an overflow or a domain error into inf/nan, which the
    # kernel reports as NONFINITE; Python raises instead (math.cosh(800), math.cos(inf))
    def rhs(x, params, coef, scal, trig, out, aux):
        try:
            return fn(x, params, coef, scal, trig, out, aux)
        except (ArithmeticError, ValueError):
            return NONFINITE
    return rhs


def _quiet(fn: Callable) -> Callable:
    # numpy scalars warn where numba silently gives inf/nan; the kernel checks for those itself
    @functools.wraps(fn)
    def call(*args):
        with np.errstate(all="ignore"):
            return fn(*args)
    return call


#: |d(shape state)/dt| (1/s) at or under which a held posture counts as still (`_resting`): the
#: first start's posture has about 1e-15 (the rounding of atanh), a hold after a motion falls
#: under it within seconds.
REST_RATE = 1e-12


def _resting(step: Callable) -> Callable:
    """robust_step with a shortcut for a constant posture already reached (no harmonics, no blend,
    the shape states' derivative under REST_RATE): the right-hand side does not depend on the
    phase then, so RK4's four stages are equal and a step only advances the phase by dt times
    its rate; the full step would move the shape states by under dt * REST_RATE. 5 us instead of
    0.3 ms: what the loop runs while the arm is still after a first start."""
    def robust_step(x, k, aux, dt, params, coef, scal, *data):
        last = x.shape[0] - 1
        if (scal[kernel.BLEND, kernel.B_ACTIVE] == 0.0
                and scal[kernel.ACTIVE, kernel.S_HARMONICS] == 0.0
                and np.abs(k[:last]).max() <= REST_RATE and math.isfinite(k[last])):
            x[last] += dt * k[last]
            return OK
        return step(x, k, aux, dt, params, coef, scal, *data)
    return robust_step


@functools.cache
def interpreted() -> Kernel:
    """The kernel's own Python source, run by the interpreter: every numba function of
    `cpg.kernel`'s modules is rebuilt from its `py_func` over a copy of its module's globals in
    which every numba function (its own module's or an imported one) is replaced by its
    interpreted twin, so no call reaches numba. Built once (a few ms)."""
    modules = [importlib.import_module(f"cpg.kernel.{info.name}")
               for info in pkgutil.iter_modules(kernel.__path__)]
    dispatchers = {id(value): value for module in modules for value in vars(module).values()
                   if hasattr(value, "py_func")}
    namespaces = {module.__name__: dict(vars(module)) for module in modules}
    twins: dict[int, Callable] = {}
    for key, dispatcher in dispatchers.items():
        fn = dispatcher.py_func
        twins[key] = types.FunctionType(fn.__code__, namespaces[fn.__module__], fn.__name__,
                                        fn.__defaults__, fn.__closure__)
    twins[id(kernel.rhs)] = _guarded_rhs(twins[id(kernel.rhs)])
    twins[id(kernel.robust_step)] = _resting(twins[id(kernel.robust_step)])
    for namespace in namespaces.values():
        for name, value in namespace.items():
            if id(value) in twins and value is dispatchers.get(id(value)):
                namespace[name] = twins[id(value)]
    entry = {name: _quiet(twins[id(getattr(kernel, name))])
             for name in ("rhs", "robust_step", "advance", "outputs")}
    return Kernel("interpreted", **entry)


# ---------------------------------------------------------------------------- numba's cache
class NotCached(Exception):
    """Raised (inside `no_compiling`) where numba was about to compile instead of load."""


@contextmanager
def no_compiling() -> Iterator[None]:
    """Within: a kernel function numba cannot load from its cache raises `NotCached` instead of
    compiling (numba's compile event comes after the cache lookup missed)."""
    from numba.core import event

    class Refuse(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            raise NotCached(str(ev.data.get("dispatcher", "?")) if ev.data else "?")

        def on_end(self, ev: event.Event) -> None:
            pass

    with event.install_listener("numba:compile", Refuse()):
        yield


def exercise(chosen: Kernel, report: Callable[[str, float], None] | None = None) -> None:
    """Call each entry point of `chosen` once with the argument types an oscillator passes (on a
    throwaway two-joint oscillator): this compiles, or loads from the cache,
    every signature the loop uses. `report(what, seconds)` after each."""
    from cpg.motion import FourierMotion
    from cpg.oscillator import BoundedOscillator
    from cpg.params import Gains, JointLimits

    limits = JointLimits(lower=[-1.0, -1.0], upper=[1.0, 1.0], max_velocity=[2.0, 2.0])
    motion = FourierMotion(offset=[0.1, 0.0], cos=[[0.2], [0.1]], sin=[[0.0], [0.1]],
                           period=4.0, name="warm-up")
    # built on the interpreted kernel, so that building it compiles nothing
    osc = BoundedOscillator(limits, Gains(), motion, position=[0.0, 0.0],
                            kernel_impl=interpreted())
    osc.use_kernel(chosen)
    calls = (("rhs", osc._refresh), ("robust_step", osc.step), ("advance", lambda: osc.advance(2)),
             ("outputs", lambda: osc.y))
    for name, call in calls:
        start = time.perf_counter()
        call()
        if report is not None:
            report(name, time.perf_counter() - start)


def prepare_loading() -> None:
    """Do now, in this thread, the one-time part of a first `load_compiled`: numba's typing and
    target registries (imports of extension modules, about 0.3 s, that hold the GIL for tens of
    ms at a time). A later `load_compiled` in another thread then takes about 0.08 s and holds
    the GIL only for a few ms at a time (measured beside a 1 kHz loop: 3 to 6 late periods)."""
    from cpg.numba_hooks import refresh_cpu_target

    refresh_cpu_target()


def load_compiled() -> bool:
    """Load every compiled entry point from numba's cache, never compiling: True when they all
    came from it (then `COMPILED` runs at full speed from its first call), False when one is not
    there. Takes about 0.35 s when they are; safe in a thread beside a loop."""
    try:
        with no_compiling():
            exercise(COMPILED)
    except NotCached:
        return False
    return True


def cache_location() -> str:
    """Where numba keeps the compiled kernel, in words."""
    from numba.core import config

    return config.CACHE_DIR or "the __pycache__ folders beside cpg/kernel"


def main(argv: list[str] | None = None) -> int:
    """`icpg warm-up [--quiet]`: compile the kernel into numba's cache, with a progress line
    (numba warns by itself when it cannot save it); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print("usage: icpg warm-up [--quiet]\n\nCompile the CPG kernel into numba's cache "
              "(NUMBA_CACHE_DIR, or __pycache__\nbeside cpg/kernel), so that the first "
              "`icpg serve` runs the compiled kernel from its\nfirst tick (without it, the "
              "loop starts on the interpreted kernel and compiles in\nthe background).")
        return 0
    quiet = "--quiet" in argv
    say = (lambda text, end="\n": None) if quiet else (
        lambda text, end="\n": print(text, end=end, flush=True))
    start = time.perf_counter()
    if load_compiled():
        say(f"icpg warm-up: the CPG kernel is already compiled ({cache_location()}; loaded in "
            f"{time.perf_counter() - start:.2f} s)")
        return 0
    say(f"icpg warm-up: compiling the CPG kernel into {cache_location()}:", end="")
    exercise(COMPILED, lambda name, s: say(f" {name} {s:.1f} s", end=""))
    say(f"; done in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
