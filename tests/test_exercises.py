"""Exercises designed from a form (motions.exercises): built with IK + Fourier, checked, refused with reasons."""

from __future__ import annotations

import math
import os
import pickle
import signal

import numpy as np
import pytest
from pydantic import ValidationError

from cpg import JointLimits
from motions.exercises import (
    CircleExercise, ExerciseRefused, FigureEightExercise, LineExercise, build_exercise, build_in_worker,
    describe, parse_exercise, plane_basis, shutdown_worker, task_path, worker_pid,
)
from motions.library import entry_from_record
from motions.robots import load_robot

ROBOT = load_robot("iiwa")
CENTRE = (0.6, 0.0, 0.5)


def _fk_path(build, count: int = 2000) -> np.ndarray:
    """End-effector points (count, 3) m of the built Fourier motion over one period (robot FK)."""
    phis = np.arange(count) * (build.motion.period / count)
    q = build.motion.evaluate_many(phis)[0]
    return ROBOT.forward_kinematics_many(q)


def test_tilted_7cm_circle_builds_and_its_motion_traces_the_circle_within_1mm():
    spec = CircleExercise(name="tilted7", radius=0.07, centre=CENTRE, plane="tilted", tilt_deg=30, period=8.0)
    build = build_exercise(spec)
    assert build.fit_error_mm < 0.05 + 1e-9  # the default tolerance
    assert 0 < build.t_min < spec.period
    pts = _fk_path(build)
    e1, e2, n = plane_basis("tilted", 30)
    np.testing.assert_allclose(n, [-math.sin(math.radians(30)), 0, math.cos(math.radians(30))], atol=1e-12)
    d = pts - np.asarray(CENTRE)
    h = d @ n                                       # off the plane
    rho = np.linalg.norm(d - np.outer(h, n), axis=1)  # in-plane distance from the centre
    dist = np.hypot(h, rho - 0.07)
    assert dist.max() < 1e-3, f"max distance to the designed circle {dist.max() * 1e3:.3f} mm"
    # the whole circle is travelled, once, in order
    angle = np.unwrap(np.arctan2(d @ e2, d @ e1))
    assert abs(abs(angle[-1] - angle[0]) - 2 * math.pi) < 0.01
    assert np.all(np.diff(angle) * np.sign(angle[-1] - angle[0]) > 0)
    # the preview path is the designed circle itself
    assert build.path.shape == (spec.samples, 3)
    np.testing.assert_allclose(np.linalg.norm(build.path - np.asarray(CENTRE), axis=1), 0.07, atol=1e-12)
    # the motion is inside the robot's limits at its period
    build.motion.check(ROBOT.limits, spec.period)


@pytest.mark.parametrize("radius, centre", [(0.5, CENTRE), (0.05, (1.5, 0.0, 0.5))], ids=["too_large", "out_of_reach"])
def test_unreachable_circle_is_refused_naming_the_point(radius, centre):
    spec = CircleExercise(name="nope", radius=radius, centre=centre, plane="vertical", period=10.0)
    with pytest.raises(ExerciseRefused) as info:
        build_exercise(spec)
    err = info.value
    assert err.reason == "unreachable"
    assert err.point is not None and 0 <= err.point < spec.samples
    expected = spec_points(spec)[err.point]
    np.testing.assert_allclose(err.position, expected, atol=1e-12)
    # in cm and plain words: the part of the circle and where it is, no sample index
    assert "the circle's " in str(err) and "out of the arm's reach" in str(err)
    assert f"at ({round(100 * expected[0], 1):g}, " in str(err) and ") cm" in str(err) and " cm away" in str(err)
    assert "point" not in str(err) and " m " not in str(err) and "mm" not in str(err)


def spec_points(spec) -> np.ndarray:
    tau = np.arange(spec.samples) * (spec.period / spec.samples)
    return task_path(spec).points(tau, spec.period)


def test_patient_narrow_limits_refuse_naming_the_joint_and_the_limit():
    # joint 1 turns the arm sideways: +-5 deg cannot cover a 10 cm horizontal circle 0.6 m out
    lower, upper = ROBOT.limits.lower.copy(), ROBOT.limits.upper.copy()
    lower[0], upper[0] = math.radians(-5), math.radians(5)
    patient = JointLimits(lower, upper, ROBOT.limits.max_velocity)
    spec = CircleExercise(name="wide", radius=0.1, centre=CENTRE, plane="horizontal", period=10.0, samples=64)
    build_exercise(spec)  # the robot alone can
    with pytest.raises(ExerciseRefused) as info:
        build_exercise(spec, patient)
    err = info.value
    assert err.reason == "position_limit"
    assert err.joint == "lbr_iiwa_joint_1" and err.joint_index == 0
    assert err.limit in ("lower", "upper")
    assert err.bound == pytest.approx(math.radians(-5 if err.limit == "lower" else 5))
    assert abs(err.value) >= math.radians(5)
    assert err.point is not None and len(err.position) == 3
    assert "joint 1 (lbr_iiwa_joint_1)" in str(err) and "limit 5.0 deg" in str(err).replace("-5.0", "5.0")


def test_patient_speed_limit_refuses_naming_the_joint_and_t_min():
    slow = JointLimits(ROBOT.limits.lower, ROBOT.limits.upper, np.full(7, math.radians(5)))
    spec = CircleExercise(name="quick", radius=0.1, centre=CENTRE, plane="vertical", period=6.0, samples=64)
    robot_build = build_exercise(spec)
    with pytest.raises(ExerciseRefused) as info:
        build_exercise(spec, slow)
    err = info.value
    assert err.reason == "speed_limit" and err.limit == "max_velocity"
    assert err.bound == pytest.approx(math.radians(5))
    # T_min scales with the speed limit: 40 deg/s -> 5 deg/s is 8 times longer
    assert err.t_min == pytest.approx(robot_build.t_min * 8, rel=1e-6)
    assert err.joint in ROBOT.joint_names and f"{err.t_min:.2f} s" in str(err)


def test_line_and_figure_eight_build_and_follow_their_paths():
    line = LineExercise(name="reach", length=0.2, centre=CENTRE, direction=(1, 0, 0.2), period=8.0, samples=128)
    built = build_exercise(line)
    pts = _fk_path(built)
    d = np.array([1, 0, 0.2]) / np.linalg.norm([1, 0, 0.2])
    off = pts - np.asarray(CENTRE)
    along = off @ d
    assert np.max(np.linalg.norm(off - np.outer(along, d), axis=1)) < 1e-3
    assert along.max() == pytest.approx(0.1, abs=1e-3) and along.min() == pytest.approx(-0.1, abs=1e-3)

    eight = FigureEightExercise(name="eight", size=0.16, centre=CENTRE, plane="horizontal", period=12.0, samples=128)
    built8 = build_exercise(eight)
    assert built8.fit_error_mm < 0.05 + 1e-9
    pts8 = _fk_path(built8)
    np.testing.assert_allclose(pts8[:, 2], CENTRE[2], atol=1e-3)           # in the horizontal plane
    assert np.ptp(pts8[:, 1]) == pytest.approx(0.16, abs=2e-3)            # 16 cm wide (lateral)
    assert np.ptp(pts8[:, 0]) == pytest.approx(0.08, abs=2e-3)            # 8 cm deep
    # it crosses itself at the centre twice per period
    near = np.linalg.norm(pts8 - np.asarray(CENTRE), axis=1) < 2e-3
    assert near[0] and near[len(near) // 2]


def test_form_validation_names_the_field():
    with pytest.raises(ValidationError) as info:
        parse_exercise({"shape": "circle", "name": "c", "radius": -0.1, "centre": [0.6, 0, 0.5],
                        "plane": "horizontal", "period": 5})
    assert info.value.errors()[0]["loc"][-1] == "radius"
    with pytest.raises(ValidationError, match="tilt_deg"):
        parse_exercise({"shape": "circle", "name": "c", "radius": 0.1, "centre": [0.6, 0, 0.5],
                        "plane": "tilted", "period": 5})
    with pytest.raises(ValidationError, match="tilt_deg applies only"):
        parse_exercise({"shape": "figure_eight", "name": "c", "size": 0.1, "centre": [0.6, 0, 0.5],
                        "plane": "vertical", "tilt_deg": 10, "period": 5})
    with pytest.raises(ValidationError, match="direction"):
        parse_exercise({"shape": "line", "name": "l", "length": 0.1, "centre": [0.6, 0, 0.5],
                        "direction": [0, 0, 0], "period": 5})
    with pytest.raises(ValidationError):
        parse_exercise({"shape": "square", "name": "s", "centre": [0.6, 0, 0.5], "period": 5})
    with pytest.raises(ValidationError):
        parse_exercise({"shape": "circle", "name": "c", "radius": 0.1, "centre": [float("nan"), 0, 0.5],
                        "plane": "horizontal", "period": 5})


def test_refusal_survives_pickling_with_its_fields():
    err = ExerciseRefused("m", reason="position_limit", exercise="e", point=3, position=[1, 2, 3],
                          joint="j", joint_index=0, limit="upper", bound=1.0, value=1.2)
    back = pickle.loads(pickle.dumps(err))
    assert back.to_dict() == err.to_dict() and str(back) == "m"


def test_worker_process_gives_the_same_result_and_the_same_refusals_and_outlives_a_kill():
    spec = CircleExercise(name="tilted7", radius=0.07, centre=CENTRE, plane="tilted", tilt_deg=30, period=8.0,
                          samples=64)
    try:
        here = build_exercise(spec)
        there = build_in_worker(spec, ROBOT.limits, timeout=120)
        assert there.harmonics == here.harmonics
        assert there.fit_error_mm == pytest.approx(here.fit_error_mm, rel=1e-9)
        assert there.t_min == pytest.approx(here.t_min, rel=1e-9)
        np.testing.assert_allclose(there.motion.cos, here.motion.cos, atol=1e-12)
        np.testing.assert_allclose(there.motion.sin, here.motion.sin, atol=1e-12)
        np.testing.assert_allclose(there.motion.offset, here.motion.offset, atol=1e-12)
        np.testing.assert_allclose(there.path, here.path, atol=0)
        bad = CircleExercise(name="far", radius=0.05, centre=(1.5, 0, 0.5), plane="vertical", period=10.0)
        with pytest.raises(ExerciseRefused) as info:
            build_in_worker(bad, timeout=120)
        assert info.value.reason == "unreachable" and info.value.point == 0
        # the builds ran in another process, and a killed one is replaced: the next build still answers
        first = worker_pid()
        assert first != os.getpid()
        os.kill(first, signal.SIGKILL)
        again = build_in_worker(spec, timeout=120)
        np.testing.assert_allclose(again.motion.cos, here.motion.cos, atol=1e-12)
        assert worker_pid() not in (first, os.getpid())
    finally:
        shutdown_worker()


def test_a_point_beyond_the_robots_own_joint_limit_is_refused_naming_it():
    # close to the base and low: the elbow (joint 4) would have to fold past -120 deg
    spec = CircleExercise(name="low", radius=0.05, centre=(0.3, 0.0, 0.2), plane="vertical", period=20.0, samples=64)
    with pytest.raises(ExerciseRefused) as info:
        build_exercise(spec)
    err = info.value
    assert err.reason == "position_limit" and err.joint == "lbr_iiwa_joint_4" and err.limit == "lower"
    assert err.bound == pytest.approx(math.radians(-120)) and err.value < err.bound
    np.testing.assert_allclose(err.position, spec_points(spec)[err.point], atol=1e-12)
    assert "below its lower limit -120.0 deg" in str(err)


def test_library_record_loads_as_a_library_motion():
    for spec in (CircleExercise(name="c", radius=0.07, centre=CENTRE, plane="tilted", tilt_deg=30, period=8.0, samples=64),
                 FigureEightExercise(name="e", size=0.12, centre=CENTRE, plane="vertical", period=12.0, samples=64)):
        build = build_exercise(spec)
        entry = entry_from_record(build.library_record(), "exercise")
        assert entry.name == spec.name and entry.periodic and entry.nominal_period == spec.period
        assert entry.t_min == pytest.approx(build.t_min_robot)
        np.testing.assert_allclose(entry.motion.cos, build.motion.cos)
        # the stored task path is the designed curve: each of its points lies on it (a dense sampling)
        dense = task_path(spec).points(np.arange(8192) * (spec.period / 8192), spec.period)
        stored = entry.task_path(count=300)
        gap = np.min(np.linalg.norm(stored[:, None, :] - dense[None, :, :], axis=2), axis=1)
        assert gap.max() < 1e-4, gap.max()
    assert "radius 7 cm in a plane tilted 30 deg" in describe(CircleExercise(
        name="c", radius=0.07, centre=CENTRE, plane="tilted", tilt_deg=30, period=8.0))
