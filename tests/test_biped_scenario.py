"""The biped scenarios on shortened timelines: the CPG walks the gait library from standing."""

import csv
import math
import os

import numpy as np
import pytest

from motions.biped import model as M
from motions.biped import run, scenario


@pytest.fixture(scope="module")
def start_walk():
    """Standing -> 50 cm / 2 s for 6 s (1.5 strides), the paper's gains, gamma = 10."""
    return run.run_timeline(((0.0, "walk_L50_T2"),), t_end=6.0)


def test_outputs_stay_inside_the_bounds_and_speed_limit(start_walk):
    r = start_walk
    lo, hi = np.radians(M.LOWER_DEG), np.radians(M.UPPER_DEG)
    assert np.all(r.y > lo) and np.all(r.y < hi)
    assert np.abs(r.dy).max() < math.radians(M.MAX_VELOCITY_DEG)
    # continuous at the switch from standing: no jump in y or dy between samples
    assert np.abs(np.diff(r.y, axis=0)).max() < math.radians(1.0)


def test_phase_offset_settles_to_a_constant(start_walk):
    (offset,) = start_walk.phase_offsets(tail=1.0)
    assert offset["spread"] < 0.005
    assert -2.0 < offset["offset"] <= 2.0
    assert np.linalg.norm(start_walk.e1[-1]) < 1e-3


def test_zmp_inside_the_support_polygon_after_the_switch_instant(start_walk):
    """Inside everywhere except the first milliseconds after the switch from standing, where the
    acceleration reference steps (the CPG keeps y and dy continuous, not ddy)."""
    r = start_walk
    rep = r.replay
    outside = rep.zmp_margin <= 0
    assert r.t[outside].max(initial=0.0) < 0.03
    assert rep.zmp_margin[r.t > 0.03].min() > 0.01
    assert len(rep.switches) >= 2                       # it steps
    assert rep.root_x[-1] > 0.4


@pytest.mark.xfail(strict=True, reason="the ZMP leaves the polygon for ~12 ms right after the switch "
                                       "from standing (acceleration step of the CPG output)")
def test_zmp_inside_at_every_sample_including_the_switch(start_walk):
    assert start_walk.replay.zmp_margin.min() > 0


@pytest.fixture(scope="module")
def speed_up():
    """50 cm / 2 s -> 50 cm / 1 s at 4 s (the cadence doubles), 3 s after."""
    return run.run_timeline(((0.0, "walk_L50_T2"), (4.0, "walk_L50_T1")), t_end=7.0)


def _since_switch(r):
    times = np.array(r.switch_times)
    return r.t - times[np.searchsorted(times, r.t, side="right") - 1]


def test_zmp_inside_through_the_switch_to_the_fast_gait_after_the_step(speed_up):
    r = speed_up
    assert r.replay.zmp_margin[_since_switch(r) > 0.05].min() > 0.0
    assert len(r.replay.switches) >= 4
    (first, second) = r.phase_offsets(tail=0.5)
    assert second["spread"] < 0.005


@pytest.mark.xfail(strict=True, reason="the acceleration reference steps at a switch: the ZMP is "
                                       "outside for ~45 ms after 50/2 -> 50/1 (see README)")
def test_zmp_inside_through_the_switch_to_the_fast_gait_at_every_sample(speed_up):
    assert speed_up.replay.zmp_margin.min() > 0.0


def test_csv_and_figures(tmp_path):
    out = tmp_path / "biped"
    assert scenario.main(["biped", "-o", str(out), "--until", "2.0"]) == 0
    with open(out / "biped.csv") as fh:
        rows = list(csv.reader(fh))
    header = ["t", "phase", "motion", *[f"q{i}" for i in range(1, 7)], *[f"dq{i}" for i in range(1, 7)],
              "zmp_x", "support_min", "support_max"]
    assert rows[0] == header
    data = np.array([[float(x) for j, x in enumerate(row) if j != 2] for row in rows[1:]])
    assert len(data) >= 100 * 2.0
    assert np.all(np.isfinite(data))
    assert np.all(np.diff(data[:, 0]) > 0) and data[-1, 0] == pytest.approx(2.0)
    assert {row[2] for row in rows[1:]} <= {"standing", "walk_L50_T2"}
    assert np.all(data[:, -2] < data[:, -1])           # support_min < support_max
    for name in ("joints", "phase_portraits", "phase_offset", "zmp", "snapshots"):
        assert os.path.getsize(out / f"biped_{name}.png") > 10_000


def test_bad_arguments_get_one_clear_error(capsys):
    assert scenario.main(["walk"]) == 2
    assert "allowed: 'biped', 'biped-modes'" in capsys.readouterr().err
    assert scenario.main(["biped", "-o", "/tmp/unused", "--until", "-1"]) == 2
    assert "--until is -1.0" in capsys.readouterr().err
    with pytest.raises(KeyError, match="valid: walk_L50_T2"):
        run.run_timeline(((0.0, "walk_fast"),), t_end=0.1)


def test_aos_converges_faster_than_as_with_no_more_effort():
    """From standing to 50 cm / 2 s (4 s runs): AS with the same gains, or twice them, spends
    more convergence effort than AOS and still converges later."""
    aos = scenario.mode_run(10.0, 1.0, t_end=4.0)
    for scale in (1.0, 2.0):
        as_ = scenario.mode_run(0.0, scale, t_end=4.0)
        assert as_["effort"] > aos["effort"]
        assert aos["t_conv"] < as_["t_conv"]
    assert aos["t_conv"] < 1.0
