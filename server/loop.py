"""A fixed-rate loop on absolute deadlines, with timing statistics. It knows nothing about HTTP.

Tick k is due at `t0 + k * dt` (monotonic clock), so sleeping errors never accumulate into drift.
When the work of a tick ends after the next deadline the loop counts an *overrun*; when whole
deadlines were missed it hands the number of due ticks to the tick function (`tick(steps)` with
steps > 1), so the caller can advance simulated time by the same amount and stay in step with the
wall clock.

The loop sleeps until `spin_s` before the deadline and busy-waits the rest (0 = sleep only): the
kernel's wake-up latency on a loaded machine is often longer than the spin, and the spin is
measured in bench/bench_load.py. Timing goes into caller-provided arrays (in the runtime, the
shared-memory block), so readers in another process compute statistics without asking the loop.

The tick function must not raise; if it does anyway, the exception is counted and handed to
`on_error`, and the loop carries on with the next deadline.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Collect the youngest generation only when this much slack (s) is left before the deadline,
#: and at most every this many ticks: the collector never runs inside a tick.
GC_SLACK_S = 0.0005
GC_EVERY_TICKS = 1000


@dataclass(frozen=True)
class LoopCounters:
    """Counters since the loop started."""

    ticks: int       # tick() calls
    steps: int       # deadlines served (>= ticks; the difference was skipped)
    overruns: int    # ticks whose work ended after the next deadline
    errors: int      # exceptions that escaped tick()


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
    overruns: int                # ticks whose work ended after the next deadline, since start
    skipped: int                 # deadlines missed entirely (steps - ticks)
    errors: int                  # exceptions that escaped tick()
    window: int                  # number of periods the statistics cover
    window_overruns: int         # overruns among the periods of the window
    window_overrun_share: float  # window_overruns / window (0..1)

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


def timing_statistics(periods: np.ndarray, work: np.ndarray, counters: LoopCounters,
                      rate_hz: float) -> LoopTiming:
    """Statistics of a loop at `rate_hz` from copies of its period and work windows (s, NaN
    where unwritten) and its counters. A period counts as an overrun in the window when it is
    longer than 2 dt (the tick after it started more than a period late)."""
    dt = 1.0 / rate_hz
    periods = periods[np.isfinite(periods)]
    work = work[np.isfinite(work)]
    if periods.size:
        mean = float(periods.mean())
        p99 = float(np.percentile(periods, 99))
        pmax = float(periods.max())
        p99_err = float(np.percentile(np.abs(periods - dt), 99))
        rate = 1.0 / mean if mean > 0 else 0.0
        late = int(np.count_nonzero(periods > 2.0 * dt))
    else:
        mean = p99 = pmax = p99_err = rate = 0.0
        late = 0
    ms = 1e3
    return LoopTiming(
        target_rate_hz=rate_hz, rate_hz=rate, mean_period_ms=mean * ms, p99_period_ms=p99 * ms,
        max_period_ms=pmax * ms, p99_period_error_ms=p99_err * ms,
        mean_work_ms=float(work.mean()) * ms if work.size else 0.0,
        p99_work_ms=float(np.percentile(work, 99)) * ms if work.size else 0.0,
        ticks=counters.ticks, steps=counters.steps, overruns=counters.overruns,
        skipped=counters.steps - counters.ticks, errors=counters.errors,
        window=int(periods.size), window_overruns=late,
        window_overrun_share=late / periods.size if periods.size else 0.0)


class FixedRateLoop:
    """Run `tick(steps: int) -> None` at `rate_hz` in the calling thread (`run()`).

    Args:
        tick: called once per deadline with the number of loop periods due (normally 1).
        rate_hz: tick rate, Hz.
        periods, work: float64 ring buffers (same length) that receive each wake-to-wake period
            and each tick's work time, s.
        counters: int64 array; indices `ticks_at`, `steps_at`, `overruns_at`, `errors_at`,
            `index_at` receive the counters (the runtime passes its shared header).
        spin_s: busy-wait this long before each deadline instead of sleeping (s, 0 = never).
        on_error: called with the exception when `tick` raises.
    """

    def __init__(self, tick: Callable[[int], None], rate_hz: float, *, periods: np.ndarray,
                 work: np.ndarray, counters: np.ndarray, index_at: int, ticks_at: int,
                 steps_at: int, overruns_at: int, errors_at: int, spin_s: float = 0.0,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if periods.shape != work.shape or periods.size < 2:
            raise ValueError("periods and work must be equal-length arrays of at least 2")
        self._tick = tick
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.spin_s = max(0.0, min(float(spin_s), self.dt))
        self._periods, self._work, self._counters = periods, work, counters
        self._at = (index_at, ticks_at, steps_at, overruns_at, errors_at)
        self._on_error = on_error
        self._stop = False

    def stop(self) -> None:
        """Ask the loop to return after the current tick (safe from any thread)."""
        self._stop = True

    def run(self) -> None:
        """Serve deadlines until `stop()`. The cyclic garbage collector is disabled for the
        duration; the youngest generation is collected only in slack time between ticks."""
        dt, spin = self.dt, self.spin_s
        clock, sleep = time.perf_counter, time.sleep
        periods, work, counters = self._periods, self._work, self._counters
        index_at, ticks_at, steps_at, overruns_at, errors_at = self._at
        size = periods.size
        was_enabled = gc.isenabled()
        gc.disable()
        t0 = clock()
        k = 0                     # index of the deadline being served
        last_wake = -1.0
        since_gc = 0
        try:
            while not self._stop:
                deadline = t0 + k * dt
                delay = deadline - clock()
                if delay > spin:
                    sleep(delay - spin)
                while clock() < deadline:          # the spin (returns at once when late)
                    pass
                wake = clock()
                # every deadline up to now is due; a late wake serves the missed ones in one call
                due = max(1, int((wake - t0) / dt) - k + 1)
                try:
                    self._tick(due)
                except BaseException as exc:  # noqa: BLE001 - the loop must survive anything
                    counters[errors_at] += 1
                    if self._on_error is not None:
                        try:
                            self._on_error(exc)
                        except Exception:  # noqa: BLE001
                            pass
                done = clock()
                k += due
                i = int(counters[index_at]) % size
                periods[i] = (wake - last_wake) if last_wake >= 0 else np.nan
                work[i] = done - wake
                counters[index_at] += 1
                counters[ticks_at] += 1
                counters[steps_at] += due
                if done > t0 + k * dt:
                    counters[overruns_at] += 1
                last_wake = wake
                since_gc += 1
                if since_gc >= GC_EVERY_TICKS and t0 + k * dt - clock() > GC_SLACK_S:
                    since_gc = 0
                    gc.collect(0)
        finally:
            if was_enabled:
                gc.enable()
