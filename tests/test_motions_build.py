"""Spec files, the builder and `icpg motions`: what a therapist adds, and what is refused (and why)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from motions import cli
from motions.build import MotionBuildError, build_library, build_motion
from motions.library import load_library
from motions.paths import CirclePath, LinePath, WaypointPath, read_waypoints_csv
from motions.robots import load_robot
from motions.spec import MotionSpec, load_spec

ROBOT = load_robot("iiwa")


def _write(folder, name, spec: dict):
    path = folder / f"{name}.json"
    path.write_text(json.dumps(spec))
    return path


def test_therapist_motions_circle_any_plane_line_and_csv_waypoints(tmp_path):
    specs, out = tmp_path / "specs", tmp_path / "lib"
    specs.mkdir()
    _write(specs, "tilted", {"name": "tilted", "robot": "iiwa", "period": 9.0, "path": {
        "type": "circle", "centre": [0.55, 0.05, 0.45], "radius": 0.07, "normal": [0.3, 0.5, 1.0]}})
    _write(specs, "sweep", {"name": "sweep", "robot": "iiwa", "period": 6.0, "path": {
        "type": "line", "start": [0.6, -0.12, 0.5], "end": [0.6, 0.12, 0.55]}})
    (specs / "loop.csv").write_text("x,y,z\n0.65,0,0.5\n0.6,0.07,0.52\n0.53,0,0.5\n0.6,-0.07,0.48\n")
    _write(specs, "loop", {"name": "loop", "robot": "iiwa", "period": 10.0,
                           "path": {"type": "waypoints", "csv": "loop.csv"}})
    assert cli.main(["build", "--robot", "iiwa", "--specs", str(specs), "--out", str(out), "-q"]) == 0
    lib = load_library("iiwa", str(out))
    assert lib.names == ["loop", "sweep", "tilted"]
    loop = lib.get("loop")
    assert len(loop.record["task"]["waypoints"]) == 4  # stored inline: the library is self-contained
    for e in lib:
        assert e.fit_error_mm <= 0.05 and 0 < e.t_min < e.nominal_period
        tau, f, _ = e.motion.sample(count=500)
        err = np.linalg.norm(ROBOT.forward_kinematics_many(f) - e.task.points(tau, e.nominal_period), axis=1)
        assert err.max() <= 0.05e-3 * 1.02
    assert cli.main(["list", "--robot", "iiwa", "--dir", str(out)]) == 0


def test_unreachable_path_is_refused_naming_the_point(tmp_path, capsys):
    specs = tmp_path / "specs"
    specs.mkdir()
    _write(specs, "far", {"name": "far", "robot": "iiwa", "period": 10.0,
                          "path": {"type": "circle", "centre": [1.3, 0.0, 0.5], "radius": 0.1}})
    assert cli.main(["build", "--specs", str(specs), "--out", str(tmp_path / "lib"), "-q"]) == 1
    err = capsys.readouterr().err
    assert "motion 'far'" in err and "point 0" in err and "cannot reach" in err
    assert not (tmp_path / "lib").exists()  # nothing written when a spec fails


def test_period_faster_than_speed_limit_is_refused_with_t_min():
    spec = MotionSpec.model_validate({"name": "quick", "robot": "iiwa", "period": 2.0,
                                      "path": {"type": "circle", "centre": [0.6, 0, 0.5], "radius": 0.1}})
    with pytest.raises(MotionBuildError, match=r"joint 4 \(lbr_iiwa_joint_4\).*shortest feasible period is 3\.3"):
        build_motion(spec, ROBOT)


def test_posture_outside_limits_is_refused_naming_the_joint():
    # reachable, but close to the base the elbow must fold to about -152 deg, past the paper's -120
    spec = MotionSpec.model_validate({"name": "tucked", "robot": "iiwa", "path": {"type": "point", "position": [0.2, 0.0, 0.25]}})
    with pytest.raises(MotionBuildError, match=r"joint 4 \(lbr_iiwa_joint_4\) at -15\d\.\d+ deg, outside its limit -120") as info:
        build_motion(spec, ROBOT)
    assert info.value.joint == "lbr_iiwa_joint_4"


def test_circle_crossing_a_limit_is_refused_naming_point_and_joint():
    spec = MotionSpec.model_validate({"name": "low", "robot": "iiwa", "period": 10.0, "path": {
        "type": "circle", "centre": [0.3, 0.0, 0.4], "radius": 0.1, "normal": [0, 0, 1]}})
    with pytest.raises(MotionBuildError, match=r"point \d+ \(t = [\d.]+ s, at \[.*\] m\) needs joint 4") as info:
        build_motion(spec, ROBOT)
    assert info.value.point is not None and info.value.joint == "lbr_iiwa_joint_4"


@pytest.mark.parametrize("spec, message", [
    ({"name": "c", "robot": "iiwa", "path": {"type": "circle", "centre": [0.6, 0, 0.5], "radius": 0.1}}, "needs a nominal 'period'"),
    ({"name": "p", "robot": "iiwa", "period": 5, "path": {"type": "point", "position": [0.6, 0, 0.5]}}, "has no period"),
    ({"name": "c", "robot": "iiwa", "period": 5, "path": {"type": "circle", "centre": [0.6, 0, 0.5], "radius": -0.1}}, "path.circle.radius"),
    ({"name": "c", "robot": "iiwa", "period": 5, "path": {"type": "spiral"}}, "path"),
    ({"name": "c", "robot": "iiwa", "period": 5, "colour": "red", "path": {"type": "point", "position": [0.6, 0, 0.5]}}, "colour"),
    ({"name": "Bad Name", "robot": "iiwa", "path": {"type": "point", "position": [0.6, 0, 0.5]}}, "name"),
    ({"name": "l", "robot": "iiwa", "period": 5, "path": {"type": "line", "start": [0.6, 0, 0.5], "end": [0.6, 0, 0.5]}}, "apart"),
])
def test_bad_spec_is_one_clear_error(tmp_path, spec, message):
    path = _write(tmp_path, "s", spec)
    with pytest.raises(ValueError, match=message) as info:
        load_spec(str(path))
    assert str(path) in str(info.value)


def test_stale_library_files_removed_other_files_kept(tmp_path):
    specs, out = tmp_path / "specs", tmp_path / "lib"
    specs.mkdir()
    out.mkdir()
    _write(specs, "c", {"name": "c", "robot": "iiwa", "path": {"type": "point", "position": [0.6, 0, 0.5]}})
    (out / "old.json").write_text(json.dumps({"format": 1, "robot": "iiwa", "name": "old"}))
    (out / "notes.json").write_text(json.dumps({"mine": True}))
    report = build_library("iiwa", str(specs), str(out))
    assert [p.endswith("old.json") for p in report.removed] == [True]
    assert sorted(p.name for p in out.iterdir()) == ["c.json", "notes.json"]


def test_paths_are_closed_and_smooth():
    line = LinePath(start=(0.5, 0, 0.5), end=(0.7, 0, 0.5))
    assert np.allclose(line.points(0.0, 8.0), [0.5, 0, 0.5]) and np.allclose(line.points(4.0, 8.0), [0.7, 0, 0.5])
    h = 1e-5
    for t in (0.0, 4.0):  # at rest at both ends
        v = (line.points(t + h, 8.0) - line.points(t - h, 8.0)) / (2 * h)
        assert np.linalg.norm(v) < 1e-6
    circle = CirclePath(centre=(0.6, 0, 0.5), radius=0.1, normal=(0, 0, 1))
    assert np.allclose(circle.points(0.0, 10.0), circle.points(10.0, 10.0))
    assert np.allclose(circle.points(2.5, 10.0), [0.6, 0.1, 0.5])  # counter-clockwise about +z
    square = WaypointPath(waypoints=((0.7, 0, 0.5), (0.6, 0.1, 0.5), (0.5, 0, 0.5), (0.6, -0.1, 0.5)))
    tau = np.linspace(0, 10, 1001)
    p = square.points(tau, 10.0)
    assert np.allclose(p[0], p[-1]) and np.allclose(p[0], [0.7, 0, 0.5])
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert step.max() < 2 * step.mean()  # no jumps


def test_waypoint_csv_errors_name_file_and_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z\n0.6,0,0.5\n0.6,zero,0.5\n")
    with pytest.raises(ValueError, match=r"bad\.csv:3: "):
        read_waypoints_csv(str(bad))
    few = tmp_path / "few.csv"
    few.write_text("0.6,0,0.5\n0.7,0,0.5\n")
    with pytest.raises(ValueError, match="at least 3 waypoints"):
        read_waypoints_csv(str(few))
    dup = tmp_path / "dup.csv"
    dup.write_text("0.6,0,0.5\n0.7,0,0.5\n0.6,0.1,0.5\n0.6,0,0.5\n")
    with pytest.raises(ValueError, match="coincide"):
        read_waypoints_csv(str(dup))


def test_icpg_dispatches_motions_list(capsys):
    from icpg.cli import main

    assert main(["motions", "list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out[:3]] == ["horizontal_circle", "vertical_circle", "centre"]
    assert main(["motions", "rebuild"]) == 2
