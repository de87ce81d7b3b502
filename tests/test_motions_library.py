"""The generated iiwa library: contents, the paper's geometry, T_min from cpg, loader errors."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pinocchio as pin
import pytest

from cpg import ConstantMotion, FourierMotion
from motions.build import build_library
from motions.library import default_directory, load_library
from motions.robots import load_robot

ROBOT = load_robot("iiwa")
LIB = load_library("iiwa")
CENTRE = np.array([0.6, 0.0, 0.5])


def test_paper_motions_are_there():
    assert LIB.names[:3] == ["horizontal_circle", "vertical_circle", "centre"]  # the paper's, first
    for name in ("horizontal_circle", "vertical_circle"):
        e = LIB.get(name)
        assert e.kind == "periodic" and e.nominal_period == 10.0 and isinstance(e.motion, FourierMotion)
        assert e.joint_names == ROBOT.joint_names
    centre = LIB.get("centre")
    assert centre.kind == "posture" and isinstance(centre.motion, ConstantMotion) and centre.t_min == 0.0


def test_unknown_motion_lists_names():
    with pytest.raises(KeyError, match="valid motions: horizontal_circle, vertical_circle, centre, "):
        LIB.get("spiral")


@pytest.mark.parametrize("name", LIB.names)
def test_t_min_is_cpgs_and_nominal_period_is_feasible(name):
    e = LIB.get(name)
    assert e.t_min == pytest.approx(e.motion.t_min(ROBOT.limits), rel=1e-9, abs=1e-12)
    if e.periodic:
        assert e.t_min < e.nominal_period
        e.motion.check(ROBOT.limits, period=e.nominal_period)  # raises if infeasible
        assert e.record["fit_error_mm"] <= e.record["tolerance_mm"]


def test_circles_share_the_centre_and_have_radius_10_cm():
    h, v = LIB.get("horizontal_circle").task_path(count=400), LIB.get("vertical_circle").task_path(count=400)
    for path, normal in ((h, [0, 0, 1]), (v, [1, 0, 0])):
        assert np.allclose(path.mean(axis=0), CENTRE, atol=1e-12)
        assert np.allclose(np.linalg.norm(path - CENTRE, axis=1), 0.1)
        assert np.allclose((path - CENTRE) @ normal, 0.0, atol=1e-12)  # horizontal / vertical plane
    assert np.allclose(ROBOT.forward_kinematics(LIB.get("centre").motion.position), CENTRE, atol=1e-9)


@pytest.mark.parametrize("name", ["horizontal_circle", "vertical_circle", "forward_line", "rounded_square"])
def test_fitted_joint_motion_draws_the_path_with_orientation_held(name):
    e = LIB.get(name)
    tau, f, _ = e.motion.sample(count=1000)
    desired = e.task.points(tau, e.nominal_period)
    err = np.linalg.norm(ROBOT.forward_kinematics_many(f) - desired, axis=1)
    assert err.max() <= 0.05e-3 * 1.02
    rot = max(np.linalg.norm(pin.log3(ROBOT.tool_rotation.T @ ROBOT.ee_pose(q).rotation)) for q in f[::10])
    assert rot < np.radians(0.05)


def test_task_path_at_another_period_is_the_same_curve_retimed():
    e = LIB.get("horizontal_circle")
    p10, p5 = e.task_path(period=10.0, count=100), e.task_path(period=5.0, count=100)
    assert np.allclose(p10, p5)  # k-th sample at phase k T / count: the same fraction of the lap
    with pytest.raises(ValueError, match="period"):
        e.task_path(period=-1.0)


def _same_record(a, b, path=""):
    if isinstance(a, float) or isinstance(b, float):
        assert abs(a - b) <= 1e-9 * max(1.0, abs(a)), path
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same_record(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            _same_record(a[k], b[k], f"{path}.{k}")
    else:
        assert a == b, path


@pytest.mark.slow
def test_builder_is_deterministic_and_committed_library_is_up_to_date(tmp_path):
    """Rebuilding twice gives the same bytes; the committed files are what the specs give (to 1e-9,
    so another machine's last-digit floating-point differences do not matter)."""
    first = build_library("iiwa", out=str(tmp_path / "a"))
    build_library("iiwa", out=str(tmp_path / "b"))
    committed = sorted(f for f in os.listdir(default_directory("iiwa")) if f.endswith(".json"))
    assert sorted(os.path.basename(p) for p in first.paths) == committed
    for fname in committed:
        assert (tmp_path / "a" / fname).read_bytes() == (tmp_path / "b" / fname).read_bytes(), fname
        with open(os.path.join(default_directory("iiwa"), fname)) as fh:
            _same_record(json.load(fh), json.loads((tmp_path / "a" / fname).read_text()), fname)


def test_malformed_library_file_is_named(tmp_path):
    shutil.copy(os.path.join(default_directory("iiwa"), "horizontal_circle.json"), tmp_path / "h.json")
    record = json.loads((tmp_path / "h.json").read_text())
    record["cos"] = record["cos"][:3]
    (tmp_path / "h.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match=r"h\.json: .*cos: expected 7 rows"):
        load_library("iiwa", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="icpg motions build"):
        load_library("iiwa", str(tmp_path / "missing"))
