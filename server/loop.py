"""A fixed-rate thread on absolute deadlines, with timing statistics. It knows nothing about HTTP.

Tick k is due at `t0 + k * dt` (monotonic clock), so sleeping errors never accumulate into drift.
When the work of a tick ends after the next deadline the loop counts an *overrun*; when whole
deadlines were missed it hands the number of due ticks to the tick function (`tick(steps)` with
steps > 1), so the caller can advance simulated time by the same amount and stay in step with the
wall clock.

The tick function must not raise; if it does anyway, the exception is logged, counted, and
handed to `on_error`, and the loop carries on with the next deadline.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopTiming:
    """Timing statistics over the last `window` ticks. Times in ms unless named otherwise."""

    target_rate_hz: float
    rate_hz: float               # measured over the window
    mean_period_ms: float
    p99_period_ms: float
    max_period_ms: float
    p99_period_error_ms: float   # 99th percentile of |period - dt|
    mean_work_ms: float          # time spent inside tick()
    p99_work_ms: float
    ticks: int                   # tick() calls since start
    steps: int                   # ticks due since start (>= ticks; the difference was skipped)
    overruns: int                # ticks whose work ended after the next deadline
    skipped: int                 # deadlines missed entirely (steps - ticks)
    errors: int                  # exceptions that escaped tick()
    window: int                  # number of periods the statistics cover

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


class FixedRateLoop:
    """Run `tick(steps: int) -> None` at `rate_hz` in a daemon thread.

    Args:
        tick: called once per deadline with the number of loop periods due (normally 1).
        rate_hz: tick rate, Hz.
        window: how many recent periods the timing statistics cover.
        on_error: called with the exception when `tick` raises (from the loop thread).
        name: thread name.
    """

    def __init__(self, tick: Callable[[int], None], rate_hz: float, *, window: int = 10000,
                 on_error: Callable[[BaseException], None] | None = None,
                 name: str = "icpg-loop", priority: int = 0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window!r}")
        self._tick = tick
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self._on_error = on_error
        self._name = name
        self.priority = int(priority)
        self.realtime = False          # True once SCHED_FIFO was granted
        self._periods = np.full(window, np.nan)   # s, ring buffer of wake-to-wake periods
        self._work = np.full(window, np.nan)      # s, ring buffer of tick() durations
        self._index = 0
        self._ticks = 0
        self._steps = 0
        self._overruns = 0
        self._errors = 0
        self._stats_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("loop already started")
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def in_loop_thread(self) -> bool:
        return self._thread is threading.current_thread()

    # -- the loop ---------------------------------------------------------------------------
    def _set_priority(self) -> None:
        if self.priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))  # this thread
            self.realtime = True
            log.info("loop thread runs SCHED_FIFO at priority %d", self.priority)
        except (OSError, AttributeError) as exc:
            log.warning("loop thread keeps normal scheduling: SCHED_FIFO %d refused (%s)",
                        self.priority, exc)

    def _run(self) -> None:
        self._set_priority()
        dt = self.dt
        clock = time.monotonic
        t0 = clock()
        k = 0                 # index of the deadline being served
        last_wake = None
        while not self._stop.is_set():
            deadline = t0 + k * dt
            delay = deadline - clock()
            if delay > 0:
                time.sleep(delay)
            wake = clock()
            # every deadline up to now is due; a late wake serves the missed ones in one call
            due = max(1, int((wake - t0) / dt) - k + 1)
            try:
                self._tick(due)
            except BaseException as exc:  # noqa: BLE001 - the loop must survive anything
                self._errors += 1
                log.exception("loop tick raised; continuing")
                if self._on_error is not None:
                    try:
                        self._on_error(exc)
                    except Exception:  # noqa: BLE001
                        log.exception("loop on_error handler raised")
            done = clock()
            k += due
            with self._stats_lock:
                i = self._index % self._periods.size
                self._periods[i] = np.nan if last_wake is None else wake - last_wake
                self._work[i] = done - wake
                self._index += 1
                self._ticks += 1
                self._steps += due
                if done > t0 + k * dt:
                    self._overruns += 1
            last_wake = wake

    # -- statistics -------------------------------------------------------------------------
    def timing(self) -> LoopTiming:
        """A consistent snapshot of the timing statistics (safe from any thread)."""
        with self._stats_lock:
            periods = self._periods.copy()
            work = self._work.copy()
            ticks, steps, overruns, errors = self._ticks, self._steps, self._overruns, self._errors
        periods = periods[np.isfinite(periods)]
        work = work[np.isfinite(work)]
        if periods.size:
            mean = float(periods.mean())
            p99 = float(np.percentile(periods, 99))
            pmax = float(periods.max())
            p99_err = float(np.percentile(np.abs(periods - self.dt), 99))
            rate = 1.0 / mean if mean > 0 else 0.0
        else:
            mean = p99 = pmax = p99_err = rate = 0.0
        mean_work = float(work.mean()) if work.size else 0.0
        p99_work = float(np.percentile(work, 99)) if work.size else 0.0
        ms = 1e3
        return LoopTiming(
            target_rate_hz=self.rate_hz, rate_hz=rate, mean_period_ms=mean * ms,
            p99_period_ms=p99 * ms, max_period_ms=pmax * ms, p99_period_error_ms=p99_err * ms,
            mean_work_ms=mean_work * ms, p99_work_ms=p99_work * ms, ticks=ticks, steps=steps,
            overruns=overruns, skipped=steps - ticks, errors=errors, window=int(periods.size))
