"""The biped's gait library: ZMP design, limits, periodicity, the replayed support, rebuild."""

import json
import math
import os

import numpy as np
import pytest

from experiments.biped import build, catalog, contact, gait
from experiments.biped import model as M

LIB = catalog.load_gaits()
GAIT_NAMES = [s.name for s in gait.PAPER_GAITS]


def test_library_holds_the_papers_five_gaits_and_standing():
    assert list(LIB) == GAIT_NAMES + ["standing"]
    pairs = [(e.step_length, e.step_time) for e in LIB.values() if e.kind == "periodic"]
    assert pairs == [(0.5, 2.0), (0.5, 1.0), (0.8, 1.7), (0.2, 4.0), (0.1, 4.0)]
    assert LIB.by_step(0.8, 1.7).name == "walk_L80_T1.7"
    with pytest.raises(KeyError, match="valid: walk_L50_T2"):
        LIB["walk_L99_T9"]
    with pytest.raises(KeyError, match="no gait with step length 0.3"):
        LIB.by_step(0.3, 1.0)


@pytest.mark.parametrize("name", GAIT_NAMES)
def test_gait_keeps_the_bounds_and_the_speed_limit_with_margin(name):
    motion = LIB[name].motion
    limits = M.joint_limits()
    motion.check(limits)                               # raises if infeasible
    _, f, f1 = motion.sample(count=4000)
    margin = np.degrees(np.minimum(f - limits.lower, limits.upper - f)).min()
    assert margin > 5.0, f"{name}: {margin:.2f} deg from a bound"
    assert np.degrees(np.abs(f1).max()) < 0.9 * 180.0   # >= 10 % speed margin
    assert motion.period == pytest.approx(2 * LIB[name].step_time)  # one stride


@pytest.mark.parametrize("name", GAIT_NAMES)
def test_replayed_gait_keeps_the_zmp_inside_and_walks_its_step(name):
    """Three strides of the library motion through the support replay: the ZMP is inside the
    support polygon with margin, the support changes twice per stride and each stride moves
    the robot by two steps."""
    e = LIB[name]
    phis = np.arange(0.0, 3 * e.nominal_period, 0.0005)
    f, f1, f2, _ = e.motion.evaluate_many(phis)
    rep = contact.replay(f, f1, f2)
    assert rep.zmp_margin.min() > 0.05, f"{name}: ZMP {rep.zmp_margin.min():.4f} m from the polygon edge"
    assert len(rep.switches) == 6
    # the replay hands over when the landing foot stands still, a few mm before it is down: it
    # may lose up to ~6 mm per step in the slowest gaits
    assert rep.root_x[-1] == pytest.approx(6 * e.step_length, abs=0.04)
    assert rep.other_height.min() > -0.002          # no foot pushed into the ground
    assert rep.double.any() and not rep.double.all()


@pytest.mark.parametrize("spec", [gait.PAPER_GAITS[0], gait.PAPER_GAITS[2]], ids=lambda s: s.name)
def test_design_is_periodic_continuous_and_follows_its_zmp_plan(spec):
    d = gait.design_gait(spec)
    smp = d.samples
    # the stride-periodic coordinates do not jump: the Fourier fit reproduces every sample
    P = d.period
    phis = np.mod(smp.s - d.phase_shift, P)
    f = d.motion().evaluate_many(phis)[0]
    assert np.abs(f - np.unwrap(smp.theta, axis=0)).max() < gait.FIT_TOLERANCE
    assert np.abs(np.diff(np.unwrap(smp.theta, axis=0), axis=0)).max() < math.radians(2.0)
    # the multibody ZMP of the sampled design follows the plan (cart-table + correction)
    assert smp.zmp_plan_error < gait.ZMP_TOLERANCE
    # COM path from the cart-table model: g zmp = g x - h x'' holds for the first plan
    assert d.metrics["zmp_margin_min"] > 0.05
    assert d.metrics["zmp_plan_error_max"] < gait.FIT_ZMP_TOLERANCE + 1e-9
    # hip and feet geometry: both ankles on the ground in double support, the swing foot above
    sup = smp.support
    assert np.all(smp.ankle_a[sup == "a", 1] == 0) and np.all(smp.ankle_b[sup == "b", 1] == 0)
    assert np.all(smp.ankle_a[sup == "ab", 1] == 0) and np.all(smp.ankle_b[sup == "ab", 1] == 0)


def test_bad_gait_specs_are_refused_by_name():
    with pytest.raises(ValueError, match="step_length is -0.1"):
        gait.GaitSpec(-0.1, 1.0)
    with pytest.raises(ValueError, match="step_time"):
        gait.GaitSpec(0.5, float("nan"))


def test_rebuild_reproduces_the_committed_library(tmp_path):
    assert build.main(["--out", str(tmp_path)]) == 0
    for name in LIB:
        with open(os.path.join(tmp_path, f"{name}.json")) as fh:
            fresh = json.load(fh)
        with open(os.path.join(catalog.DEFAULT_DIRECTORY, f"{name}.json")) as fh:
            committed = json.load(fh)
        for key in ("offset", "cos", "sin", "nominal_period", "harmonics"):
            np.testing.assert_allclose(np.array(fresh[key], dtype=float), np.array(committed[key], dtype=float),
                                       atol=1e-9, err_msg=f"{name}.{key}")


def test_malformed_library_file_names_file_and_key(tmp_path):
    bad = dict(json.load(open(os.path.join(catalog.DEFAULT_DIRECTORY, "standing.json"))))
    del bad["offset"]
    path = tmp_path / "standing.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="standing.json: missing key 'offset'"):
        catalog.load_gaits(str(tmp_path))
