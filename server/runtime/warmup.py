"""The kernel a runtime process steps with, and its warm-up.

numba compiles the kernel on its first call (about 12 s, more under load) unless its cache has
it (about 0.35 s to load). The loop must be on time from its first tick, so:

- cache warm: `KernelWarmUp.start` loads the compiled kernel before the loop; the loop runs it
  from its first tick (as before);
- cache cold (a fresh install, or `cpg/kernel` edited): the loop starts on the interpreted kernel
  (`cpg.backend.interpreted`: the same source run by Python; 5 us a step while the arm is still,
  as it is after any start) while a background *process* (`python -m server.runtime.warmup`, at
  the API process's niceness) compiles it into the cache. A thread here waits for it and loads
  the result (a process compiles, not a thread: a compile holds the GIL for seconds and would
  make the loop late; the load, after `cpg.backend.prepare_loading` before the loop, takes
  about 0.1 s in a few-ms stretches); the main thread swaps the oscillator to it at a tick
  boundary (`swap_if_ready`). The swap is exact: the state and the packed arrays stay the
  oscillator's.

Until the swap a played motion runs 0.4 to 0.9 ms a step (a blend or 13 harmonics): on time on a
quiet host, late now and then under load; `icpg warm-up` at install avoids the window.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from cpg import backend

if TYPE_CHECKING:
    from server.runtime.tick import Runtime

log = logging.getLogger("icpg.runtime")



class KernelWarmUp:
    """Chooses the kernel before the loop (`start`) and swaps to the compiled one once a
    background compile is done (`swap_if_ready`, main thread, at a tick boundary)."""

    def __init__(self) -> None:
        #: True until the loop runs the compiled kernel (or the warm-up gave up): the tick polls
        self.pending = False
        self._loaded = False           # set by the loader thread; read by the tick
        self._child: subprocess.Popen | None = None
        self._started = time.monotonic()
        self._compile_s = 0.0
        self._load_s = 0.0
        self._closing = False

    @classmethod
    def start(cls, nice: int = 0) -> KernelWarmUp:
        """Before the loop: make `cpg.backend.active` the compiled kernel when numba's cache has
        it, else the interpreted one with a background compile started at niceness `nice` (the
        API process's: below the loop's, and no lower, so that it ends soon even on a busy
        host)."""
        warm = cls()
        t0 = time.perf_counter()
        if backend.load_compiled():
            log.info("kernel: compiled, loaded from numba's cache in %.2f s",
                     time.perf_counter() - t0)
            return warm
        try:
            interpreted = backend.interpreted()
            backend.exercise(interpreted)
        except Exception:  # noqa: BLE001 - the kernel source is not plain Python any more
            log.exception("kernel: the interpreted kernel does not run; compiling before the "
                          "loop starts (seconds)")
            backend.exercise(backend.COMPILED)
            return warm
        backend.prepare_loading()
        backend.use(interpreted)
        root = str(Path(backend.__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        warm._child = subprocess.Popen([sys.executable, "-m", "server.runtime.warmup", str(nice)],
                                       env=env,
                                       stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        warm.pending = True
        log.info("kernel: not in numba's cache (%s): the loop starts on the interpreted kernel "
                 "while process %d compiles it (`icpg warm-up` does this ahead)",
                 backend.cache_location(), warm._child.pid)
        threading.Thread(target=warm._wait_and_load, name="icpg-kernel-warm-up",
                         daemon=True).start()
        return warm

    def _wait_and_load(self) -> None:
        child = self._child
        assert child is not None
        code = child.wait()
        self._compile_s = time.monotonic() - self._started
        if self._closing:
            return
        if code != 0:
            log.warning("kernel: the background compile exited with %d; the loop keeps the "
                        "interpreted kernel", code)
            self.pending = False
            return
        t0 = time.perf_counter()
        if not backend.load_compiled():
            log.warning("kernel: compiled, but not found in numba's cache (%s: writable?); the "
                        "loop keeps the interpreted kernel: run `icpg warm-up`",
                        backend.cache_location())
            self.pending = False
            return
        self._load_s = time.perf_counter() - t0
        self._loaded = True

    def swap_if_ready(self, runtime: Runtime) -> None:
        """Main thread, between ticks: step with the compiled kernel once it is loaded."""
        if not self._loaded:
            return
        backend.use(backend.COMPILED)        # for an oscillator built later (new limits)
        runtime.osc.use_kernel(backend.COMPILED)
        self.pending = False
        log.info("kernel: compiled in the background in %.1f s and loaded in %.2f s; the loop "
                 "runs it from seq %d", self._compile_s, self._load_s, runtime.seq)

    def close(self) -> None:
        """Stop a background compile still running (the runtime is exiting)."""
        child = self._child
        self._closing = True
        if child is not None and child.poll() is None:
            child.terminate()
            try:
                child.wait(2.0)
            except subprocess.TimeoutExpired:
                child.kill()


def main(argv: list[str]) -> int:
    """The background compile (argv: [niceness]): `cpg.backend.main`, quietly. A Ctrl-C in a
    terminal reaches it too: the runtime stops it instead (`KernelWarmUp.close`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:          # the runtime's own niceness (the loop's, -10) is not for a compile
        os.setpriority(os.PRIO_PROCESS, 0, int(argv[0]) if argv else 0)
    except OSError:
        pass
    return backend.main(["--quiet"])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
