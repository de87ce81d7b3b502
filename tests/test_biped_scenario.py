"""The biped scenarios on shortened timelines: the CPG walks the gait library from standing."""

import csv
import math
import os

import numpy as np
import pytest

from experiments.biped import model as M
from experiments.biped import run, scenario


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


def test_zmp_inside_at_every_sample_including_the_switch(start_walk):
    """The switch from standing is blended (ddy continuous): the ZMP stays inside throughout."""
    r = start_walk
    rep = r.replay
    assert rep.zmp_margin.min() > 0.05
    assert len(rep.switches) >= 2                       # it steps
    assert rep.root_x[-1] > 0.4


def test_the_blend_keeps_the_acceleration_reference_continuous(start_walk):
    """Without the blend ddy steps at the switch (~27 rad/s^2 at once) and the ZMP leaves the
    polygon for ~12 ms; with it ddy changes by < 1 rad/s^2 per 1 ms step."""
    assert np.abs(np.diff(start_walk.ddy, axis=0)).max() < 1.0
    plain = run.run_timeline(((0.0, "walk_L50_T2"),), t_end=0.5, blend_posture=0.0)
    assert np.abs(np.diff(plain.ddy, axis=0)).max() > 10.0
    assert plain.replay.zmp_margin.min() < 0


def _step_share(r, k: int, i: int) -> float:
    """Share of a step (0 .. 2 over the stride) of window k's gait at sample i."""
    return (r.phase[i] / r.library[r.names[k]].step_time) % 2.0


@pytest.fixture(scope="module")
def speed_up():
    """50 cm / 2 s -> 50 cm / 1 s asked at 4 s (the cadence doubles), run to 8 s."""
    return run.run_timeline(((0.0, "walk_L50_T2"), (4.0, "walk_L50_T1")), t_end=8.0)


def test_switch_takes_effect_early_in_the_next_single_support(speed_up):
    r = speed_up
    t_eff = r.switch_times[1]
    assert 4.0 <= t_eff <= 4.0 + 2.0                    # within one step of the old gait
    i = int(np.searchsorted(r.t, t_eff))
    assert _step_share(r, 0, i) % 1.0 == pytest.approx(0.7, abs=0.01)
    # the new gait is entered at the same share of the stride: no jump in the gait's phase
    assert _step_share(r, 1, i + 1) == pytest.approx(_step_share(r, 0, i), abs=0.01)


def test_zmp_inside_through_the_switch_to_the_fast_gait_at_every_sample(speed_up):
    r = speed_up
    assert r.replay.zmp_margin.min() > 0.03
    assert len(r.replay.switches) >= 4
    (first, second) = r.phase_offsets(tail=0.5)
    assert second["spread"] < 0.005


@pytest.fixture(scope="module")
def paper():
    """The paper's whole 70 s timeline at the default settings (~5 s at dt = 0.5 ms)."""
    return run.run_timeline()


@pytest.mark.slow
def test_paper_timeline_keeps_the_zmp_inside_at_every_sample(paper):
    r = paper
    assert r.names == [n for _, n in run.PAPER_TIMELINE]          # every entry took effect
    for k in range(len(r.names)):
        assert r.replay.zmp_margin[r.window(k)].min() > 0.02, r.names[k]
    assert r.replay.zmp_margin.min() > 0.02


@pytest.mark.slow
def test_paper_timeline_bounds_speed_phase_offsets_and_delays(paper):
    r = paper
    lo, hi = np.radians(M.LOWER_DEG), np.radians(M.UPPER_DEG)
    assert np.all(r.y > lo + np.radians(5)) and np.all(r.y < hi - np.radians(5))
    assert np.abs(r.dy).max() < math.radians(M.MAX_VELOCITY_DEG) * 0.9
    assert np.abs(np.diff(r.y, axis=0)).max() < math.radians(1.0)
    assert np.abs(np.diff(r.ddy, axis=0)).max() < 2.0          # no acceleration steps anywhere
    offsets = r.phase_offsets(tail=1.0)
    assert len(offsets) == 6
    assert all(o["spread"] < 0.005 for o in offsets)
    for k in range(1, len(r.names)):
        old, new = r.library[r.names[k - 1]], r.library[r.names[k]]
        longer = new.kind == "periodic" and new.step_length > old.step_length
        wait = r.switch_times[k] - r.requested_times[k]
        assert 0.0 <= wait <= (2 if longer else 1) * old.step_time + 1e-9


@pytest.mark.slow
def test_switch_to_a_longer_step_waits_for_b_stance_and_keeps_the_zmp_inside():
    """50/1 -> 80/1.7 asked at 8 s, when the next early single support is A's: it takes effect
    one step later, in B's."""
    r = run.run_timeline(((0.0, "walk_L50_T2"), (4.0, "walk_L50_T1"), (8.0, "walk_L80_T1.7")), t_end=12.5)
    i = int(np.searchsorted(r.t, r.switch_times[2]))
    assert _step_share(r, 1, i) == pytest.approx(0.7, abs=0.01)
    assert 8.0 + 1.0 <= r.switch_times[2] <= 8.0 + 2.0
    assert r.replay.zmp_margin.min() > 0.02


@pytest.mark.xfail(strict=True, reason="50/1 -> 80/1.7 entered early in A's single support: B lands "
                                       "early (CPG error after the morph), the lower-foot rule hands the "
                                       "support to B while the gait's ZMP is still over A: ~240 ms outside")
@pytest.mark.slow
def test_switch_to_a_longer_step_in_a_stance_keeps_the_zmp_inside():
    """Why the rule above: the same switch forced into A's stance."""
    r = run.run_timeline(((0.0, "walk_L50_T2"), (4.0, "walk_L50_T1"), (8.0, "walk_L80_T1.7")), t_end=11.5,
                         switch_at="early-single-support-a")
    i = int(np.searchsorted(r.t, r.switch_times[2]))
    assert _step_share(r, 1, i) == pytest.approx(1.7, abs=0.01)
    assert r.replay.zmp_margin.min() > 0


@pytest.mark.slow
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
    with pytest.raises(ValueError, match="switch_at is 'soon'; allowed: 'time'"):
        run.run_timeline(((0.0, "walk_L50_T2"),), t_end=0.1, switch_at="soon")
    with pytest.raises(ValueError, match="phase_on_switch is 'x'; allowed: 'support'"):
        run.run_timeline(((0.0, "walk_L50_T2"),), t_end=0.1, phase_on_switch="x")


def test_aos_converges_faster_than_as_with_no_more_effort():
    """From standing to 50 cm / 2 s (4 s runs): AS with the same gains, or twice them, spends
    more convergence effort than AOS and still converges later."""
    aos = scenario.mode_run(10.0, 1.0, t_end=4.0)
    for scale in (1.0, 2.0):
        as_ = scenario.mode_run(0.0, scale, t_end=4.0)
        assert as_["effort"] > aos["effort"]
        assert aos["t_conv"] < as_["t_conv"]
    assert aos["t_conv"] < 1.0


def test_shifted_and_interpolated_gaits():
    """shifted(f, s)(phi) = f(phi + s); interpolate at alpha 0 / 1 is the old / new gait as a
    function of the stride share, and in between the mix at the mixed stride."""
    from experiments.biped import catalog

    lib = catalog.load_gaits()
    old, new = lib["walk_L50_T2"], lib["walk_L80_T1.7"]
    phis = np.linspace(-3.0, 9.0, 101)
    g = run.shifted(new.motion, 0.83)
    np.testing.assert_allclose(g.evaluate_many(phis)[0], new.motion.evaluate_many(phis + 0.83)[0], atol=1e-12)
    share = np.linspace(0.0, 1.0, 57)
    P0, P1 = old.nominal_period, new.nominal_period
    for alpha in (0.0, 0.3, 1.0):
        mix, period = run.interpolate(old.motion, P0, new.motion, P1, alpha)
        assert period == pytest.approx((1 - alpha) * P0 + alpha * P1)
        want = (1 - alpha) * old.motion.evaluate_many(share * P0)[0] + alpha * new.motion.evaluate_many(share * P1)[0]
        np.testing.assert_allclose(mix.evaluate_many(share * period)[0], want, atol=1e-12)
