"""The fixed-rate loop: absolute deadlines, catch-up steps, survival of exceptions."""

from __future__ import annotations

import threading
import time

import pytest

from server.loop import FixedRateLoop


def test_runs_at_the_rate_without_drift():
    steps = []
    loop = FixedRateLoop(steps.append, 200.0, window=1000)
    loop.start()
    time.sleep(1.0)
    loop.stop()
    timing = loop.timing()
    # every deadline is served exactly once, late ones in a batch: steps track wall time
    assert 190 <= sum(steps) <= 210
    assert timing.steps == sum(steps)
    assert timing.ticks == len(steps)
    assert 150 < timing.rate_hz < 250
    assert timing.window == len(steps) - 1


def test_a_slow_tick_is_an_overrun_and_the_missed_deadlines_are_handed_over():
    calls = []

    def tick(due: int) -> None:
        calls.append(due)
        if len(calls) == 5:
            time.sleep(0.05)            # 50 loop periods at 1 kHz

    loop = FixedRateLoop(tick, 1000.0)
    loop.start()
    time.sleep(0.3)
    loop.stop()
    timing = loop.timing()
    assert timing.overruns >= 1
    assert max(calls) >= 40             # the tick after the stall serves the missed periods
    assert timing.skipped == timing.steps - timing.ticks >= 40


def test_an_exception_in_the_tick_does_not_kill_the_loop():
    seen: list[BaseException] = []
    count = [0]

    def tick(due: int) -> None:
        count[0] += 1
        if count[0] % 10 == 0:
            raise RuntimeError(f"boom {count[0]}")

    loop = FixedRateLoop(tick, 500.0, on_error=seen.append)
    loop.start()
    time.sleep(0.5)
    assert loop.alive
    loop.stop()
    assert not loop.alive
    timing = loop.timing()
    assert timing.errors == len(seen) >= 10
    assert all(isinstance(e, RuntimeError) for e in seen)
    assert count[0] > 100


def test_stop_joins_the_thread_and_statistics_are_safe_from_other_threads():
    loop = FixedRateLoop(lambda due: None, 1000.0, window=100)
    loop.start()
    readers = [threading.Thread(target=lambda: [loop.timing() for _ in range(200)]) for _ in range(3)]
    for r in readers:
        r.start()
    for r in readers:
        r.join()
    loop.stop()
    assert not loop.alive
    assert loop.timing().window <= 100


@pytest.mark.parametrize("rate, window", [(0.0, 10), (-5.0, 10), (100.0, 1)])
def test_bad_construction_is_refused(rate, window):
    with pytest.raises(ValueError):
        FixedRateLoop(lambda due: None, rate, window=window)
