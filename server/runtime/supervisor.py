"""The API process's side of the runtime: start it, send it commands, watch it, restart it.

    supervisor = RuntimeSupervisor(settings, motion_names, on_event=..., on_death=...)
    supervisor.start(initial)            # spawns the process, waits until it publishes frames
    ack = supervisor.submit(Hold(id=supervisor.next_id()))   # blocks until applied or refused
    supervisor.stop()                    # Shutdown, join, unlink the shared memory

The shared-memory segment is created here, once, and outlives every runtime incarnation, so
after a crash the last published posture is still there for the next runtime to hold.

A watchdog thread waits on the process's sentinel, so a dead runtime is noticed at once (not
by polling): pending commands fail with `RuntimeUnavailable`, `on_death(exitcode)` is called,
and when it returns an `InitialState` a new runtime is started from it.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as wait_for_objects
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING

from server.runtime.commands import (Ack, Command, InitialState, Ready, RuntimeConfig,
                                     RuntimeEvent, Shutdown)
from server.runtime.process import runtime_main
from server.runtime.shared import Geometry, Header, SharedState

if TYPE_CHECKING:
    from server.config import Settings

log = logging.getLogger("icpg.supervisor")

#: How long a command may wait for its acknowledgement before it is refused with 503, s.
ACK_TIMEOUT_S = 2.0
#: How long a stop may wait for the loop to show it (many periods: the loop's next tick), s.
STOP_TIMEOUT_S = 1.0


class RuntimeUnavailable(Exception):
    """The runtime process is not running (dead, restarting or stopped), or did not answer."""


class RuntimeSupervisor:
    """Owns the runtime process and the shared memory. Thread-safe.

    Args:
        settings: the service settings (`server.config.Settings`).
        motion_names: library names in id order.
        n: joints.
        on_event: called (reader thread) with every `RuntimeEvent`.
        on_death: called (watchdog thread) with the exit code when the runtime dies unasked;
            returns the `InitialState` to restart from, or None to stay down.
        on_started: called (the starting thread) with the generation after each start.
    """

    def __init__(self, settings: Settings, motion_names: list[str], n: int, *,
                 on_event: Callable[[RuntimeEvent], None],
                 on_death: Callable[[int | None], InitialState | None],
                 on_started: Callable[[int], None] | None = None) -> None:
        self.settings = settings
        #: what a (re)started runtime is built with; the controller keeps these current
        self.motion_names = tuple(motion_names)
        self.added_motions: tuple = ()
        self.limits: tuple | None = None
        rows = max(1, int(settings.record_seconds * settings.record_rate + 0.5))
        window = max(2, int(settings.timing_window_s * settings.loop_rate))
        self.shared = SharedState.create(Geometry(n=n, slots=64, timing_window=window,
                                                  recording_rows=rows))
        self._on_event = on_event
        self._on_death = on_death
        self._on_started = on_started
        self._ctx = multiprocessing.get_context("spawn")
        self._ids = itertools.count(1)
        self._pending: dict[int, Future] = {}
        self._pending_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop_lock = threading.Lock()
        self._process: BaseProcess | None = None
        self._conn: Connection | None = None
        self._ready = threading.Event()
        self._alive = False
        self._stopping = False
        self.generation = -1
        self.deaths = 0
        self.last_exit: int | None = None
        self.died_at: float | None = None      # time.monotonic() of the last death
        self._launched_at = 0.0

    # ---------------------------------------------------------------- lifecycle
    @property
    def alive(self) -> bool:
        """True while a runtime process runs and has published its first frame."""
        return self._alive

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    def start(self, initial: InitialState) -> None:
        """Spawn a runtime from `initial` and wait until it runs (raises RuntimeError when it
        exits or does not get ready within `runtime_start_timeout_s`)."""
        self.launch(initial)
        self.wait_ready()

    def launch(self, initial: InitialState) -> None:
        """Spawn a runtime from `initial` and return at once (the process imports and warms up
        for a few seconds: do other start-up work meanwhile, then `wait_ready()`)."""
        with self._state_lock:
            if self._stopping:
                raise RuntimeUnavailable("the service is stopping")
            self.generation += 1
            parent_conn, child_conn = self._ctx.Pipe(duplex=True)
            config = RuntimeConfig(settings=self.settings.model_dump(mode="python"),
                                   motion_names=self.motion_names, shm_name=self.shared.name,
                                   initial=initial, generation=self.generation,
                                   parent_pid=os.getpid(), added_motions=self.added_motions,
                                   limits=self.limits)
            process = self._ctx.Process(target=runtime_main, args=(config, child_conn),
                                        name=f"icpg-runtime-{self.generation}", daemon=True)
            self._ready.clear()
            process.start()
            child_conn.close()
            self._process, self._conn = process, parent_conn
            self._launched_at = time.monotonic()
            threading.Thread(target=self._read, args=(parent_conn, process), daemon=True,
                             name=f"icpg-runtime-reader-{self.generation}").start()

    def wait_ready(self) -> None:
        """Wait until the launched runtime publishes frames (RuntimeError when it exits first or
        takes longer than `runtime_start_timeout_s`), then watch it."""
        process = self._process
        deadline = self._launched_at + self.settings.runtime_start_timeout_s
        while not self._ready.wait(0.05):
            if not process.is_alive():
                raise RuntimeError(f"the runtime process exited with code {process.exitcode} "
                                   "while starting (see the log above)")
            if time.monotonic() > deadline:
                process.kill()
                raise RuntimeError(f"the runtime process did not start within "
                                   f"{self.settings.runtime_start_timeout_s:g} s")
        self._alive = True
        threading.Thread(target=self._watch, args=(process,), daemon=True,
                         name=f"icpg-runtime-watchdog-{self.generation}").start()
        if self._on_started is not None:
            self._on_started(self.generation)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the runtime (Shutdown, then SIGTERM, then SIGKILL) and unlink the shared memory."""
        with self._state_lock:
            self._stopping = True
            process, conn = self._process, self._conn
        if process is not None and process.is_alive():
            try:
                with self._send_lock:
                    conn.send(Shutdown(id=next(self._ids)))
            except (OSError, ValueError):
                pass
            process.join(timeout)
            if process.is_alive():
                process.terminate()
                process.join(2.0)
            if process.is_alive():
                process.kill()
                process.join(2.0)
        self._alive = False
        self._fail_pending("the service is stopping")
        if conn is not None:
            conn.close()
        self.shared.close()

    def kill(self) -> None:
        """SIGKILL the runtime process (what a crash looks like; for tests and drills)."""
        if self._process is not None:
            self._process.kill()

    # ---------------------------------------------------------------- commands
    def stop_now(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """Ask the loop to hold the posture through the shared-memory stop channel (no pipe, no
        queue, no lock the command path holds) and wait until a published frame shows it;
        returns that frame's seq. Raises RuntimeUnavailable when the runtime is down or does
        not show it within `timeout` s."""
        if not self._alive:
            raise RuntimeUnavailable(self.down_reason())
        header = self.shared.header
        with self._stop_lock:                # the one writer of STOP_REQUEST in this process
            request = int(header[Header.STOP_REQUEST]) + 1
            header[Header.STOP_REQUEST] = request
        deadline = time.monotonic() + timeout
        while int(header[Header.STOP_APPLIED]) < request:
            if not self._alive:
                raise RuntimeUnavailable(self.down_reason())
            if time.monotonic() > deadline:
                raise RuntimeUnavailable(f"the loop did not show the stop within {timeout:g} s")
            time.sleep(0.0002)
        return int(header[Header.STOP_SEQ])

    def stop_epoch(self) -> int:
        """The stop channel's count now: a command carrying it is refused if a stop comes
        before the loop applies it."""
        return int(self.shared.header[Header.STOP_REQUEST])

    def next_id(self) -> int:
        return next(self._ids)

    def submit(self, command: Command, timeout: float = ACK_TIMEOUT_S) -> Ack:
        """Send `command` and wait for its acknowledgement (applied or refused by the runtime).
        Raises RuntimeUnavailable when the runtime is down or does not answer in `timeout` s."""
        return self.answer(command, self.send(command), timeout)

    def send(self, command: Command) -> Future[Ack]:
        """Send `command` (returns once it is in the pipe: commands are applied in the order
        sent); the future gets its acknowledgement. Raises RuntimeUnavailable when the runtime
        is down or its pipe broken."""
        if not self._alive:
            raise RuntimeUnavailable(self.down_reason())
        future: Future[Ack] = Future()
        with self._pending_lock:
            self._pending[command.id] = future
        try:
            with self._send_lock:
                self._conn.send(command)
        except (OSError, ValueError) as exc:
            with self._pending_lock:
                self._pending.pop(command.id, None)
            raise RuntimeUnavailable(f"the runtime process is not reachable: {exc}") from None
        return future

    def answer(self, command: Command, future: Future[Ack], timeout: float = ACK_TIMEOUT_S) -> Ack:
        """Wait for the acknowledgement of `command` sent with `send` (RuntimeUnavailable when
        the runtime dies or does not answer in `timeout` s)."""
        try:
            return future.result(timeout)
        except FutureTimeout:
            with self._pending_lock:
                self._pending.pop(command.id, None)
            raise RuntimeUnavailable(f"the runtime did not answer within {timeout:g} s") from None

    def down_reason(self) -> str:
        if self._stopping:
            return "the service is stopping"
        if self.last_exit is not None:
            return (f"the runtime process died (exit code {self.last_exit}); a new one is "
                    "starting")
        return "the runtime process is not running"

    # ---------------------------------------------------------------- threads
    def _fail_pending(self, reason: str) -> None:
        with self._pending_lock:
            pending, self._pending = self._pending, {}
        for future in pending.values():
            if not future.done():
                future.set_exception(RuntimeUnavailable(reason))

    def _read(self, conn: Connection, process: BaseProcess) -> None:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                return
            if isinstance(message, Ack):
                with self._pending_lock:
                    future = self._pending.pop(message.id, None)
                if future is not None and not future.done():
                    future.set_result(message)
            elif isinstance(message, RuntimeEvent):
                try:
                    self._on_event(message)
                except Exception:  # noqa: BLE001 - a bad handler must not stop the reader
                    log.exception("runtime event handler raised")
            elif isinstance(message, Ready):
                self._ready.set()

    def _watch(self, process: BaseProcess) -> None:
        wait_for_objects([process.sentinel])
        process.join()
        if self._stopping or process is not self._process:
            return
        self._alive = False
        self.deaths += 1
        self.last_exit = process.exitcode
        self.died_at = time.monotonic()
        log.error("the runtime process %d died (exit code %s)", process.pid, process.exitcode)
        self._fail_pending(f"the runtime process died (exit code {process.exitcode})")
        try:
            initial = self._on_death(process.exitcode)
        except Exception:  # noqa: BLE001
            log.exception("on_death handler raised; the runtime stays down")
            return
        if initial is None or self._stopping:
            return
        try:
            self.start(initial)
            log.warning("a new runtime process %s holds the last published posture", self.pid)
        except (RuntimeError, RuntimeUnavailable) as exc:
            log.error("could not restart the runtime: %s", exc)
