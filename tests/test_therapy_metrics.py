"""Therapy measures (server.therapy.metrics) on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.therapy.metrics import (
    cycles, distance_to_polyline, ee_speed, path_error, peak_speed_cm_s, range_of_motion, repetitions, sparc,
    sparc_per_repetition,
)

FS = 100.0


def min_jerk_speed(t, t0: float = 0.0, duration: float = 1.0, distance: float = 1.0) -> np.ndarray:
    """Speed of a minimum-jerk reach of `distance` from t0 lasting `duration` (zero outside)."""
    s = np.clip((np.asarray(t) - t0) / duration, 0.0, 1.0)
    v = distance / duration * (30 * s**2 - 60 * s**3 + 30 * s**4)
    return np.where((t >= t0) & (t <= t0 + duration), v, 0.0)


def test_sparc_of_a_minimum_jerk_bell_is_the_literature_value():
    t = np.arange(0, 1.0 + 1e-9, 1 / FS)
    value = sparc(min_jerk_speed(t), FS)
    assert -1.6 < value < -1.4, value
    # the measure does not depend on the sampling rate, the distance or the duration
    t1k = np.arange(0, 2.0 + 1e-9, 1e-3)
    assert sparc(min_jerk_speed(t1k, duration=2.0, distance=0.3), 1000.0) == pytest.approx(value, abs=0.02)


def test_sparc_orders_a_smooth_bell_above_jerky_ones():
    t = np.arange(0, 2.0, 1 / FS)
    smooth = sparc(min_jerk_speed(t, 0.0, 2.0), FS)
    two = sparc(min_jerk_speed(t, 0.0, 1.1) + min_jerk_speed(t, 0.9, 1.1), FS)          # two sub-movements
    four = sparc(sum(min_jerk_speed(t, 0.45 * k, 0.65) for k in range(4)), FS)         # four
    tremor = sparc(min_jerk_speed(t, 0.0, 2.0) * (1 + 0.3 * np.sin(2 * np.pi * 4 * t)), FS)
    noise = np.mean([sparc(min_jerk_speed(t, 0.0, 2.0) + 0.3 * np.random.default_rng(s).standard_normal(t.size), FS)
                     for s in range(5)])
    assert smooth > two > four, (smooth, two, four)
    assert smooth > tremor + 0.1 and smooth > noise + 0.1, (smooth, tremor, noise)


def test_sparc_refuses_bad_profiles():
    for bad in ([1.0], [0.0, 0.0, 0.0], [1.0, float("nan"), 1.0]):
        with pytest.raises(ValueError):
            sparc(bad, FS)
    with pytest.raises(ValueError):
        sparc([1.0, 2.0], 0.0)


def test_repetitions_match_the_synthetic_phase():
    # 37.5 s of phase at period 5 s (7.5 cycles), then a re-anchoring jump back, then 9 s at 3 s
    t = np.arange(0, 37.5 + 1e-9, 0.01)
    phase = t.copy()
    period = np.full(t.size, 5.0)
    assert repetitions(phase, period) == 7
    assert cycles(phase, 5.0)[-1] == pytest.approx(7.5)
    t2 = np.arange(0, 9.0 + 1e-9, 0.01)
    phase2 = np.concatenate([phase, 2.0 + t2])   # the phase re-anchored at 2 s when the motion switched
    period2 = np.concatenate([period, np.full(t2.size, 3.0)])
    assert cycles(phase2, period2)[-1] == pytest.approx(7.5 + 3.0, abs=1e-6)
    assert repetitions(phase2, period2) == 10
    # a posture (NaN period) counts nothing; a phase that converges at rate != 1 counts its own cycles
    assert repetitions(t, np.nan) == 0
    assert repetitions(0.5 * t, 5.0) == 3                     # 18.75 s of phase: 3.75 cycles
    assert repetitions(np.array([]), 5.0) == 0
    # a set of 2 repetitions ends at the loop period its 2nd cycle completes: the recording's
    # last sample of it may come up to one sample (10 ms) earlier; 2 samples short is not done
    assert repetitions(np.arange(0, 10.0 - 0.01 + 1e-9, 0.01), 5.0) == 2
    assert repetitions(np.arange(0, 10.0 - 0.03 + 1e-9, 0.01), 5.0) == 1


def test_sparc_per_repetition_splits_whole_cycles():
    t = np.arange(0, 10.5, 1 / FS)
    speed = sum(min_jerk_speed(t, 2.0 * k, 2.0) for k in range(6))
    reps = sparc_per_repetition(speed, FS, cycles(t, 2.0))
    assert reps.shape == (5,)  # 5 whole repetitions; the half one is left out
    assert np.all(np.abs(reps - reps[0]) < 0.05) and -1.6 < reps[0] < -1.3


def test_range_of_motion_per_joint():
    t = np.linspace(0, 10, 1001)
    q = np.column_stack([0.2 + 0.3 * np.sin(t), np.full(t.size, -0.1), 0.5 * np.cos(t)])
    rom = range_of_motion(q, lower=[-1.0, -0.5, -1.0], upper=[1.0, 0.5, 0.5])
    np.testing.assert_allclose(rom.used, [0.6, 0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(rom.share, [0.3, 0.0, 1.0 / 1.5], atol=1e-3)
    np.testing.assert_allclose(rom.used_min, [-0.1, -0.1, -0.5], atol=1e-3)
    assert not rom.outside.any()
    assert list(range_of_motion(q, lower=[-1.0, -0.05, -1.0], upper=[1.0, 0.5, 0.4]).outside) == [False, True, True]
    with pytest.raises(ValueError):
        range_of_motion(q, [0.0, 0.0], [1.0, 1.0])


def _circle(n: int, r: float = 0.1, centre=(0.6, 0.0, 0.5), phase: float = 0.0) -> np.ndarray:
    a = phase + 2 * np.pi * np.arange(n) / n
    return np.asarray(centre) + r * np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])


def test_path_error_of_points_on_the_path_is_zero_and_of_an_offset_path_is_the_offset():
    desired = _circle(256)
    on = desired[::3]                               # the polyline's own vertices
    assert path_error(on, desired).max_mm < 1e-9
    mid = 0.5 * (desired + np.roll(desired, -1, axis=0))   # on its segments (the closing one too)
    assert path_error(mid, desired).max_mm < 1e-9
    lifted = _circle(1000, phase=0.1) + [0.0, 0.0, 0.004]   # 4 mm above, anywhere along the circle
    err = path_error(lifted, desired)
    assert err.mean_mm == pytest.approx(4.0, abs=0.01) and err.max_mm == pytest.approx(4.0, abs=0.01)
    wider = _circle(1000, r=0.103, phase=0.05)      # 3 mm outside in the plane
    assert path_error(wider, desired).mean_mm == pytest.approx(3.0, abs=0.01)
    # an open polyline does not close: the far end of a segment's extension is measured to its end
    line = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(distance_to_polyline([[2.0, 0.0, 0.0], [0.5, 1.0, 0.0]], line, closed=False), [1.0, 1.0])


def test_end_effector_speed_and_peak():
    t = np.arange(0, 10, 0.01)
    pts = _circle(t.size, r=0.1)                   # one turn in 10 s: 2 pi 0.1 / 10 m/s
    speed = ee_speed(pts, t)
    assert np.median(speed) == pytest.approx(2 * math.pi * 0.1 / 10, rel=1e-3)
    assert peak_speed_cm_s(speed) == pytest.approx(2 * math.pi, rel=1e-3)
