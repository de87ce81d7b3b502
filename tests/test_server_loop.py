"""The fixed-rate loop: absolute deadlines, catch-up steps, survival of exceptions, timing
written into caller-provided arrays (the runtime's shared memory), statistics from copies."""

from __future__ import annotations

import gc
import threading
import time

import numpy as np
import pytest

from server.loop import FixedRateLoop, LoopCounters, timing_statistics

TICKS, STEPS, OVERRUNS, ERRORS, INDEX = range(5)


class Harness:
    """A loop on its own arrays, run in a thread for `seconds`."""

    def __init__(self, tick, rate: float, window: int = 1000, **kwargs) -> None:
        self.periods = np.full(window, np.nan)
        self.work = np.full(window, np.nan)
        self.counters = np.zeros(5, dtype=np.int64)
        self.rate = rate
        self.loop = FixedRateLoop(tick, rate, periods=self.periods, work=self.work,
                                  counters=self.counters, index_at=INDEX, ticks_at=TICKS,
                                  steps_at=STEPS, overruns_at=OVERRUNS, errors_at=ERRORS, **kwargs)

    def run_for(self, seconds: float) -> None:
        thread = threading.Thread(target=self.loop.run)
        thread.start()
        time.sleep(seconds)
        self.loop.stop()
        thread.join(2.0)
        assert not thread.is_alive()

    def timing(self):
        c = self.counters
        return timing_statistics(self.periods.copy(), self.work.copy(),
                                 LoopCounters(int(c[TICKS]), int(c[STEPS]), int(c[OVERRUNS]),
                                              int(c[ERRORS])), self.rate)


@pytest.mark.parametrize("spin_us", [0.0, 200.0])
def test_runs_at_the_rate_without_drift(spin_us):
    steps = []
    h = Harness(steps.append, 200.0, spin_s=spin_us * 1e-6)
    h.run_for(1.0)
    timing = h.timing()
    # every deadline is served exactly once, late ones in a batch: steps track wall time
    assert 190 <= sum(steps) <= 212
    assert timing.steps == sum(steps) and timing.ticks == len(steps)
    assert 150 < timing.rate_hz < 250
    assert timing.window == len(steps) - 1


def test_a_slow_tick_is_an_overrun_and_the_missed_deadlines_are_handed_over():
    calls = []

    def tick(due: int) -> None:
        calls.append(due)
        if len(calls) == 5:
            time.sleep(0.05)            # 50 loop periods at 1 kHz

    h = Harness(tick, 1000.0)
    h.run_for(0.3)
    timing = h.timing()
    assert timing.overruns >= 1 and timing.window_overruns >= 1
    assert max(calls) >= 40             # the tick after the stall serves the missed periods
    assert timing.skipped == timing.steps - timing.ticks >= 40


def test_an_exception_in_the_tick_does_not_kill_the_loop():
    seen: list[BaseException] = []
    count = [0]

    def tick(due: int) -> None:
        count[0] += 1
        if count[0] % 10 == 0:
            raise RuntimeError(f"boom {count[0]}")

    h = Harness(tick, 500.0, on_error=seen.append)
    h.run_for(0.5)
    timing = h.timing()
    assert timing.errors == len(seen) >= 10
    assert all(isinstance(e, RuntimeError) for e in seen)
    assert count[0] > 100


def test_the_collector_is_off_inside_the_loop_and_back_on_after():
    states = []
    h = Harness(lambda due: states.append(gc.isenabled()), 500.0)
    assert gc.isenabled()
    h.run_for(0.2)
    assert states and not any(states)
    assert gc.isenabled()


def test_the_window_wraps_and_statistics_cover_only_it():
    h = Harness(lambda due: None, 1000.0, window=100)
    h.run_for(0.3)
    timing = h.timing()
    assert timing.window == 100 and timing.ticks > 100


@pytest.mark.parametrize("rate", [0.0, -5.0])
def test_bad_construction_is_refused(rate):
    with pytest.raises(ValueError):
        Harness(lambda due: None, rate)
    with pytest.raises(ValueError):
        FixedRateLoop(lambda due: None, 100.0, periods=np.zeros(1), work=np.zeros(1),
                      counters=np.zeros(5, dtype=np.int64), index_at=4, ticks_at=0, steps_at=1,
                      overruns_at=2, errors_at=3)
