"""Helpers for the runtime tests: a `server.runtime.tick.Runtime` built in this process on a
real shared-memory segment, stepped by calling `tick()` (no loop, no timing), and commands
applied the way the runtime's receiver thread applies them."""

from __future__ import annotations

import itertools
import os
from typing import Any

from server.config import Settings
from server.runtime.commands import Command, InitialState, RuntimeConfig, Setpoint
from server.runtime.tick import Runtime
from server.runtime.reader import FrameReader
from server.runtime.shared import Geometry, Header, SharedState

_ids = itertools.count(1)


class InProcessRuntime:
    """A Runtime on its own shared memory. `send(command)` prepares it and applies it at the
    next `tick()`; `reader` decodes what the runtime published. Call `close()`."""

    def __init__(self, settings: Settings, *, motion: str | None = None,
                 period: float | None = None, initial: InitialState | None = None) -> None:
        from motions.library import load_library
        from motions.robots import load_robot

        library = load_library(settings.library or settings.robot)
        self.names = list(library.names)
        if initial is None:
            name = motion or next(n for n in self.names if library.get(n).kind == "periodic")
            entry = library.get(name)
            nominal = float(entry.nominal_period) if entry.kind == "periodic" else None
            initial = InitialState(position=None, velocity=None, setpoint=Setpoint(
                self.names.index(name), period if period is not None else nominal, 10.0))
        rows = int(settings.record_seconds * settings.record_rate)
        n = load_robot(settings.robot).limits.n
        self.shared = SharedState.create(Geometry(n=n, recording_rows=rows, timing_window=64))
        config = RuntimeConfig(settings=settings.model_dump(), motion_names=tuple(self.names),
                               shm_name=self.shared.name, initial=initial, generation=0,
                               parent_pid=os.getpid())
        self.runtime = Runtime(config, self.shared)
        self.reader = FrameReader(self.shared, self.names)

    def id(self, name: str) -> int:
        return self.names.index(name)

    @staticmethod
    def next_id() -> int:
        return next(_ids)

    def send(self, command: Command) -> None:
        self.runtime.inbox.append(self.runtime.prepare(command))

    def tick(self, steps: int = 1, times: int = 1) -> None:
        for _ in range(times):
            self.runtime.tick(steps)

    def messages(self) -> list[Any]:
        out = []
        while not self.runtime.outbox.empty():
            out.append(self.runtime.outbox.get())
        return out

    def close(self) -> None:
        self.reader = None
        self.shared.close()


def write_frames_flat_out(name: str, seconds: float) -> None:
    """Writer for the torn-read test (a spawn target): frames as fast as possible, every field
    of frame `seq` equal to `seq`, so a reader can tell a torn copy from a whole one."""
    import time

    shared = SharedState.attach(name)
    width = shared.layout.width
    seq = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for _ in range(1000):
            seq += 1
            row = shared.begin_frame(seq)
            row[:width] = float(seq)
            shared.commit_frame(seq, seq)
    shared.header[Header.HEARTBEAT_NS] = seq      # the last seq, for the reader
    shared.close()
