"""The runtime process: everything on the real-time path, and nothing else. This module is its
entry point (`runtime_main`) and its threads; the state and the tick are
`server.runtime.tick.Runtime`, the OS scheduling requests `server.runtime.scheduling`.

It owns the bounded oscillator, the program timeline, the simulated arm, the kinematics for `ee`,
the recording ring and the fixed-rate loop on absolute deadlines. It shares no interpreter with
uvicorn or the console, so their work never delays a tick through the GIL.

Threads inside it:
- the main thread runs the loop (`server.loop.FixedRateLoop`); each tick applies the commands
  that are ready, runs the program, steps the oscillator and the simulated arm, and writes one
  frame into the shared-memory ring (`server.runtime.shared`); it never blocks, never pickles and
  never waits for the API process;
- the receiver thread reads commands from the pipe, prepares them (`cpg.prepare`: the memoised
  feasibility check and what a switch needs, so the switch inside the tick is cheap) and hands
  them to the tick through a deque;
- the sender thread writes acknowledgements and events (put on a queue by the tick) to the pipe.

The process exits when told (`Shutdown`), on SIGTERM, or when the API process goes away (the pipe
closes). SIGINT is ignored: a Ctrl-C in a terminal reaches the whole process group, and the API
process decides the order of the shutdown.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
from multiprocessing.connection import Connection
from types import FrameType
from typing import TYPE_CHECKING

from server.runtime.commands import Ack, Ready, RuntimeConfig, Shutdown
from server.runtime.scheduling import configure_process
from server.runtime.shared import Header, SharedState
from server.runtime.tick import Runtime
from server.runtime.warmup import KernelWarmUp

if TYPE_CHECKING:
    from server.loop import FixedRateLoop

log = logging.getLogger("icpg.runtime")

#: The runtime says it is ready once its loop has run this long (s): the first ticks of a new
#: process take first-time paths and overlap the service's own start-up. Every kernel entry point
#: has run once before the first tick (`warmup`, `Runtime.__init__`); 0.5 s before, 0.3 s of a
#: warm start's 3 s.
READY_AFTER_S = 0.2
#: How often the receiver thread checks that the API process still exists (s).
PARENT_CHECK_S = 0.1


def _receiver(runtime: Runtime, conn: Connection, loop: FixedRateLoop) -> None:
    """Read commands until Shutdown; stop the loop when the API process goes away."""
    parent = runtime.config.parent_pid
    while True:
        try:
            if not conn.poll(PARENT_CHECK_S):
                if os.getppid() != parent:
                    break
                continue
            command = conn.recv()
        except (EOFError, OSError):
            break
        try:
            ready = runtime.prepare(command)
        except Exception as exc:  # noqa: BLE001 - answer, do not die
            runtime.outbox.put(Ack(id=getattr(command, "id", -1), accepted=False, seq=runtime.seq,
                                   t=float(runtime.osc.t), message=f"refused: {exc}",
                                   previous=runtime.setpoint, new=runtime.setpoint,
                                   status_code=422))
            continue
        runtime.inbox.append(ready)
        if isinstance(command, Shutdown):
            return                  # the tick applies it and stops the loop
    log.warning("the API process went away; the runtime stops")
    runtime.stop_requested = True
    loop.stop()


def _sender(runtime: Runtime, conn: Connection) -> None:
    while True:
        message = runtime.outbox.get()
        if message is None:
            return
        try:
            conn.send(message)
        except (OSError, ValueError, EOFError):
            return


def runtime_main(config: RuntimeConfig, conn: Connection) -> None:
    """Entry point of the runtime process (`multiprocessing` spawn target)."""
    from server.loop import FixedRateLoop

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=str(config.settings.get("log_level", "info")).upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    shared = SharedState.attach(config.shm_name)
    # compiled from the first tick when numba's cache has the kernel, else interpreted while a
    # background process compiles it (`server.runtime.warmup`)
    try:
        nice = os.getpriority(os.PRIO_PROCESS, config.parent_pid)
    except OSError:
        nice = 0
    kernel = KernelWarmUp.start(nice)
    runtime = Runtime(config, shared)
    header = shared.header
    header[Header.WRITER_PID] = os.getpid()
    header[Header.GENERATION] = config.generation
    settings = runtime.settings
    sys.setswitchinterval(settings.switch_interval_s)

    ready = Ready(pid=os.getpid(), generation=config.generation)
    warm_until = int(READY_AFTER_S * settings.loop_rate)

    def tick(steps: int) -> None:
        if kernel.pending:                 # at a tick boundary: the compiled kernel when loaded
            kernel.swap_if_ready(runtime)
        runtime.tick(steps)
        if runtime.stop_requested:
            loop.stop()
        nonlocal warm_until
        if warm_until > 0:
            warm_until -= steps
            if warm_until <= 0:            # the loop has run a while: ready for clients
                runtime.outbox.put(ready)

    loop = FixedRateLoop(tick, settings.loop_rate, periods=shared.periods,
                         work=shared.work, counters=header, index_at=Header.TIMING_INDEX,
                         ticks_at=Header.TICKS, steps_at=Header.STEPS,
                         overruns_at=Header.OVERRUNS, errors_at=Header.ERRORS,
                         spin_s=settings.loop_spin_us * 1e-6,
                         on_error=lambda exc: runtime._fault(f"loop tick raised {exc!r}"))

    def on_term(signum: int, frame: FrameType | None) -> None:
        runtime.stop_requested = True
        loop.stop()

    signal.signal(signal.SIGTERM, on_term)
    notes = configure_process(settings)
    # everything built so far lives until exit: out of the collector's reach
    gc.collect()
    gc.freeze()
    receiver = threading.Thread(target=_receiver, args=(runtime, conn, loop),
                                name="icpg-runtime-commands", daemon=True)
    sender = threading.Thread(target=_sender, args=(runtime, conn), name="icpg-runtime-acks",
                              daemon=True)
    sender.start()
    receiver.start()
    log.info("runtime %d (generation %d) at %g Hz%s", os.getpid(), config.generation,
             settings.loop_rate, "; " + "; ".join(notes) if notes else "")
    try:
        loop.run()
    finally:
        kernel.close()
        runtime.outbox.put(None)
        sender.join(1.0)
        shared.close()
