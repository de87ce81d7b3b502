"""How the runtime process asks the OS for timely ticks, as the settings say: niceness, a short
fair-scheduler time slice, CPU affinity, SCHED_FIFO and locked memory (`configure_process`)."""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from server.config import Settings

log = logging.getLogger("icpg.runtime")

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class _SchedAttr(ctypes.Structure):
    """Linux's `struct sched_attr` (sched_setattr(2))."""

    _fields_ = [("size", ctypes.c_uint32), ("policy", ctypes.c_uint32),
                ("flags", ctypes.c_uint64), ("nice", ctypes.c_int32),
                ("priority", ctypes.c_uint32), ("runtime", ctypes.c_uint64),
                ("deadline", ctypes.c_uint64), ("period", ctypes.c_uint64),
                ("util_min", ctypes.c_uint32), ("util_max", ctypes.c_uint32)]


_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}


def _request_slice(slice_us: float) -> str:
    """Ask the fair scheduler for a custom slice for this thread (EEVDF, Linux 6.12+): a waking
    task with a short slice gets an early deadline and preempts at once. Still SCHED_OTHER."""
    number = _SYS_SCHED_SETATTR.get(os.uname().machine)
    if number is None:
        return f"time slice not set (sched_setattr unknown on {os.uname().machine})"
    libc = ctypes.CDLL(None, use_errno=True)
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), policy=0, flags=0,
                      nice=os.getpriority(os.PRIO_PROCESS, 0), runtime=int(slice_us * 1000))
    result = libc.syscall(number, 0, ctypes.byref(attr), 0)
    if result != 0:
        return f"time slice {slice_us:g} us refused: {os.strerror(ctypes.get_errno())}"
    return f"time slice {slice_us:g} us"


def _lock_memory() -> str:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        return f"mlockall refused: {os.strerror(ctypes.get_errno())}"
    return "memory locked (mlockall)"


def configure_process(settings: Settings) -> list[str]:
    """CPU affinity, SCHED_FIFO and mlockall as the settings ask; returns what happened."""
    notes = []
    if settings.loop_nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, settings.loop_nice)
            notes.append(f"nice {settings.loop_nice}")
        except OSError as exc:
            notes.append(f"nice {settings.loop_nice} refused ({exc}); niceness "
                         f"{os.getpriority(os.PRIO_PROCESS, 0)}")
            log.warning("runtime: nice %d refused (%s)", settings.loop_nice, exc)
    if settings.loop_slice_us and settings.loop_priority <= 0:
        notes.append(_request_slice(settings.loop_slice_us))
    if settings.loop_cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.loop_cpu})
            notes.append(f"pinned to CPU {settings.loop_cpu}")
        except OSError as exc:
            notes.append(f"CPU affinity {settings.loop_cpu} refused: {exc}")
    if settings.loop_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.loop_priority))
            notes.append(f"SCHED_FIFO priority {settings.loop_priority}")
        except (OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO {settings.loop_priority} refused ({exc}); normal scheduling")
        notes.append(_lock_memory())
    return notes
