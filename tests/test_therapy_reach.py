"""A patient's reach (server.therapy.reach*): the joint bounds it derives and the exercise checks in
cm and plain words, without a server."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
from hypothesis import given, note, strategies as st
from pydantic import ValidationError

from motions.exercises import CircleExercise, LineExercise
from motions.ik import solve_pose
from motions.reach import axis_radii, box_grid, solve_region
from motions.robots import load_robot
from server.limits import check_limits_of
from server.therapy.reach import Reach, limit_text, offset_text, reach_text
from server.therapy.reach_checks import outside_refusal, peak_hand_speed_cm_s, period_above, speed_refusal
from server.therapy.reach_limits import (GRID_MOST_PER_AXIS, GRID_STEP_CM, derive_limits)
from server.validation import MIN_RANGE, MIN_SPEED_LIMIT, CommandError

ROBOT = load_robot("iiwa")
LIMITS = ROBOT.limits


def reach(start=(50.0, 0.0, 40.0), forward=10.0, back=5.0, left=10.0, right=10.0, up=12.0,
          down=5.0, speed=20.0) -> Reach:
    return Reach(start_cm=start, forward_cm=forward, back_cm=back, left_cm=left, right_cm=right,
                 up_cm=up, down_cm=down, top_speed_cm_s=speed)


def grid_of(r: Reach) -> np.ndarray:
    return box_grid(r.low_m(), r.high_m(), GRID_STEP_CM / 100, GRID_MOST_PER_AXIS)


def test_a_region_around_a_reachable_start_gives_bounds_inside_the_robots_holding_every_grid_posture():
    r = reach()
    derived = derive_limits(r, ROBOT, LIMITS)
    lower, upper = np.array(derived.lower), np.array(derived.upper)
    vmax = np.array(derived.max_velocity)
    assert np.all(lower >= LIMITS.lower) and np.all(upper <= LIMITS.upper)
    assert np.all(upper - lower >= MIN_RANGE)
    assert np.all(vmax >= MIN_SPEED_LIMIT) and np.all(vmax <= LIMITS.max_velocity)
    check_limits_of(derived, LIMITS, ROBOT.joint_names)       # what the patient's record gets
    # the grid fills the box: its corners, faces and inside (5 cm apart at most here)
    points = grid_of(r)
    assert derived.points == len(points) == 4 * 5 * 5
    np.testing.assert_allclose(points.min(axis=0), r.low_m())
    np.testing.assert_allclose(points.max(axis=0), r.high_m())
    assert np.max(np.linalg.norm(np.diff(points, axis=0), axis=1)) <= 0.05 + 1e-9  # walked as neighbours
    # every grid point, solved from the rest posture as an exercise's first point is, lies inside
    for p in points:
        q = solve_pose(ROBOT, p).q
        assert np.all(q > lower) and np.all(q < upper), p
    # narrower than the robot's: the hand goes nowhere near most of its range
    assert np.all(upper - lower < LIMITS.upper - LIMITS.lower)


def test_the_speed_limits_keep_each_joint_alone_under_the_top_hand_speed():
    """qdot_j <= v / r_j with r_j the largest distance from joint j's axis to the hand over the
    region (capped by the robot's, at least MIN_SPEED_LIMIT): at every grid posture, joint j at
    its limit alone moves the hand at most at the top speed."""
    r = reach(speed=15.0)
    derived = derive_limits(r, ROBOT, LIMITS)
    vmax = np.array(derived.max_velocity)
    solved = solve_region(ROBOT, r.start_m(), grid_of(r))
    radius = solved.radius.max(axis=0)
    expected = np.maximum(np.minimum(0.15 / np.maximum(radius, 1e-12), LIMITS.max_velocity),
                          MIN_SPEED_LIMIT)
    np.testing.assert_allclose(vmax, expected, rtol=1e-12)
    for q in solved.q:
        hand = axis_radii(ROBOT, q) * vmax                      # m/s, each joint alone
        assert np.all(hand <= 0.15 + 1e-9), hand
    # joint 1 turns the whole arm: 50-60 cm out it is the slowest; the wrist's last joint turns
    # the hand about itself (its axis passes through the hand): the robot's own limit
    assert vmax[0] == pytest.approx(0.15 / radius[0]) and vmax[0] < math.radians(20)
    assert radius[6] < 1e-6 and vmax[6] == LIMITS.max_velocity[6]
    # the hand speed the limit allows scales with the top speed (below the robot's caps)
    faster = np.array(derive_limits(reach(speed=30.0), ROBOT, LIMITS).max_velocity)
    assert faster[0] == pytest.approx(2 * vmax[0])


def test_a_tiny_region_gives_narrow_bounds_widened_to_the_minimum_range():
    r = reach(forward=0, back=0, left=0, right=0, up=0, down=0)
    derived = derive_limits(r, ROBOT, LIMITS)
    assert derived.points == 1
    lower, upper = np.array(derived.lower), np.array(derived.upper)
    width = upper - lower
    assert np.all(width >= MIN_RANGE) and np.all(width < MIN_RANGE * 1.001), width
    q = solve_pose(ROBOT, r.start_m()).q
    assert np.all(q > lower) and np.all(q < upper)
    np.testing.assert_allclose(0.5 * (lower + upper), q, atol=1e-12)   # widened about the posture
    check_limits_of(derived, LIMITS, ROBOT.joint_names)


@pytest.mark.parametrize("where, start, extents, words", [
    ("far forward", (50.0, 0.0, 40.0), dict(forward=45.0),
     r"the region at [\d.]+ cm forward from the start point, \([\d.]+, 0, 40\) cm, is out of the arm's "
     r"reach .* \(it stays [\d.]+ cm away\)"),
    ("the start", (150.0, 0.0, 40.0), {}, r"the start point, \(150, 0, 40\) cm, is out of the arm's reach"),
    ("near the base", (40.0, 0.0, 40.0), dict(back=20.0, down=15.0),
     r"reach: at [\d.]+ cm back.* from the start point, \(.*\) cm, the arm would need joint 4 at "
     r"-[\d.]+ deg, past its own limit -120.0 deg"),
])
def test_an_unreachable_region_is_a_422_naming_where_in_cm(where, start, extents, words):
    sizes = dict(forward=0.0, back=0.0, left=0.0, right=0.0, up=0.0, down=0.0) | extents
    with pytest.raises(CommandError) as info:
        derive_limits(reach(start=start, **sizes), ROBOT, LIMITS)
    err = info.value
    assert err.status_code == 422 and err.detail["key"] == "reach", err.message
    assert err.message.startswith("reach: ") and re.search(words, err.message), err.message
    assert len(err.detail["position_cm"]) == 3 and " m " not in err.message and "mm" not in err.message


@st.composite
def regions(draw) -> tuple[Reach, np.ndarray]:
    """A region in front of the robot (its start point 45-60 cm forward, 35-50 cm up, extents
    up to 12 cm) and 5 points inside it, as fractions of the box."""
    start = (draw(st.floats(45, 60)), draw(st.floats(-10, 10)), draw(st.floats(35, 50)))
    sizes = [draw(st.floats(0, 12)) for _ in range(6)]
    r = reach(start, *sizes, speed=draw(st.floats(1, 60)))
    fractions = np.array(draw(st.lists(st.tuples(*[st.floats(0, 1)] * 3), min_size=5, max_size=5)))
    return r, fractions


@given(regions())
def test_every_point_of_a_region_is_inside_its_bounds_or_the_region_is_refused_naming_it(case):
    r, fractions = case
    note(reach_text(r))
    try:
        derived = derive_limits(r, ROBOT, LIMITS)
    except CommandError as exc:
        assert exc.status_code == 422 and exc.detail["key"] == "reach" and " cm" in exc.message
        return
    lower, upper = np.array(derived.lower), np.array(derived.upper)
    assert np.all(lower >= LIMITS.lower) and np.all(upper <= LIMITS.upper)
    assert np.all(upper - lower >= MIN_RANGE)
    for p in r.low_m() + fractions * (r.high_m() - r.low_m()):
        q = solve_pose(ROBOT, p).q                  # as an exercise's first point is solved
        assert np.all(q > lower) and np.all(q < upper), (p, np.degrees(q))


def test_the_derivation_is_quick_enough_for_a_rest_call():
    """The largest grid (6 x 6 x 6 points) of a 25 x 50 x 24 cm region: well under 1 s."""
    r = reach(start=(57.5, 0.0, 40.0), forward=12.5, back=12.5, left=25, right=25, up=12, down=12)
    derive_limits(r, ROBOT, LIMITS)                           # warm: the first call loads code
    began = time.perf_counter()
    derived = derive_limits(r, ROBOT, LIMITS)
    took = time.perf_counter() - began
    print(f"derivation: {derived.points} points in {took * 1e3:.0f} ms")
    assert derived.points == GRID_MOST_PER_AXIS ** 3 and took < 1.0


def test_the_reach_model_refuses_what_a_therapist_cannot_mean():
    for bad in (dict(forward_cm=-1), dict(up_cm=51), dict(top_speed_cm_s=0),
                dict(top_speed_cm_s=float("nan")), dict(start_cm=(50, 0)), dict(back_cm="5"),
                dict(start_cm=(500, 0, 40)), dict(colour="red")):
        data = reach().model_dump() | bad
        with pytest.raises(ValidationError):
            Reach.model_validate(data)
    assert Reach.model_validate(reach().model_dump(mode="json")) == reach()


def test_offsets_and_the_reach_in_words():
    start = np.array([0.5, 0.0, 0.4])
    assert offset_text(start + [0.15, 0.1, 0.12], start) == \
        "15 cm forward, 10 cm to the left and 12 cm up from the start point"
    assert offset_text(start + [-0.05, -0.025, 0.0], start) == \
        "5 cm back and 2.5 cm to the right from the start point"
    assert offset_text(start, start) == "the start point"
    r = reach()
    assert limit_text(r, ["forward"]) == "up to 10 cm in front of the start point"
    assert limit_text(r, ["left", "back"]) == "up to 10 cm to the left and 5 cm behind the start point"
    assert reach_text(reach()) == ("10 cm forward, 5 cm back, 10 cm left, 10 cm right, 12 cm up, "
                                   "5 cm down of the start point (50, 0, 40) cm; top hand speed "
                                   "20 cm/s")


# ------------------------------------------------------------------------------- exercise checks
def test_a_circle_past_the_top_of_the_reach_is_refused_in_cm_naming_the_side():
    r = reach(up=12.0)
    # a vertical circle of radius 10 cm centred 5 cm above the start: its top is 15 cm up
    spec = CircleExercise(name="big", radius=0.10, centre=(0.5, 0.0, 0.45), plane="vertical", period=8)
    err = outside_refusal(spec, r)
    assert err is not None and err.status_code == 422 and err.detail["key"] == "reach"
    assert err.message == ("exercise 'big': the circle's top 3 cm is outside this patient's reach "
                           "(up to 12 cm above the start point): make the shape smaller or move its "
                           "centre")
    assert err.detail["outside_cm"] == {"up": pytest.approx(3.0, abs=0.01)}
    # two sides: the most first, each with where the region ends
    wide = CircleExercise(name="wide", radius=0.12, centre=(0.5, 0.0, 0.45), plane="vertical", period=8)
    message = outside_refusal(wide, reach(up=12.0, down=7.0, left=10.0, right=10.0)).message
    assert "the circle's top 5 cm, its left 2 cm and its right 2 cm are outside" in message
    assert "(up to 12 cm above, 10 cm to the left and 10 cm to the right of the start point)" in message
    assert "point" not in message.replace("start point", "")
    # inside (to the edge): nothing to say
    assert outside_refusal(CircleExercise(name="ok", radius=0.07, centre=(0.5, 0.0, 0.45),
                                          plane="vertical", period=8), r) is None
    assert outside_refusal(LineExercise(name="edge", length=0.17, centre=(0.5, 0.0, 0.435),
                                        direction=(0, 0, 1), period=8), r) is None


@given(st.floats(-5, 5), st.floats(0.5, 8))
def test_a_line_past_a_side_is_refused_with_how_far(shift_cm, past_cm):
    r = reach(forward=10.0, back=5.0)
    # a line along x from the back side, ending past_cm beyond the front one
    length = 0.15 + past_cm / 100
    spec = LineExercise(name="reach_out", length=length, centre=(0.45 + length / 2, shift_cm / 100, 0.4),
                        direction=(1, 0, 0), period=8)
    err = outside_refusal(spec, r)
    assert err is not None and err.detail["outside_cm"] == {"forward": pytest.approx(past_cm, abs=0.01)}
    assert "the line's front" in err.message and "up to 10 cm in front of the start point" in err.message


def test_a_period_too_short_for_the_top_speed_says_how_fast_and_what_to_choose():
    r = reach(up=25, down=25, left=25, right=25, forward=25, back=25, speed=20.0)
    spec = CircleExercise(name="fast", radius=0.20, centre=(0.5, 0.0, 0.4), plane="vertical", period=4)
    assert peak_hand_speed_cm_s(spec, 4.0) == pytest.approx(2 * math.pi * 20 / 4, rel=1e-5)
    err = speed_refusal(spec, r, None)
    assert err is not None and err.detail["key"] == "period" and err.detail["reason"] == "hand_speed"
    assert err.message == ("exercise 'fast': at 4 s per repetition the hand would move at 31.4 cm/s; "
                           "this patient's top speed is 20 cm/s: choose 6.3 s or longer")
    # the joints' T_min (under the derived speed limits) longer still: that is the one to choose
    assert "choose 7.5 s or longer" in speed_refusal(spec, r, 7.42).message
    # the hand within the top speed but the joints too fast: said so, with their period
    slow = spec.model_copy(update={"period": 8.0})
    assert speed_refusal(slow, r, None) is None and speed_refusal(slow, r, 6.0) is None
    err = speed_refusal(slow, r, 8.0)
    assert err is not None and err.detail["reason"] == "speed_limit"
    assert "the arm's joints would turn faster than this patient's top hand speed (20 cm/s)" in err.message
    assert "choose 8.1 s or longer" in err.message
    assert (period_above(6.0), period_above(6.04), period_above(6.15)) == (6.1, 6.1, 6.2)
