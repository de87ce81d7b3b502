"""Tests of the console's parts without a browser: geometry and colour helpers, the state view,
the period bounds, the paper's program (accepted by the real controller), and a real console
serving a real controller (inputs follow commands made outside the page)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.console_support import wait_for
from web.controls import (MODE_AOS, MODE_AS, PERIOD_STEP, display_name,
                          paper_rehabilitation_program, slider_bounds)
from web.panels import History, decimate, fraction_of_limits
from web.scene import (TRACE_OLD_RGB, TRACE_RGB, EndEffectorTrace, closed_path_segments,
                       fading_colors, open_path_segments)
from web.state_view import StateView, program_view


# ---------------------------------------------------------------- scene helpers
def test_closed_path_joins_last_point_to_first() -> None:
    points = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]])
    segments = closed_path_segments(points)
    assert segments.shape == (3, 2, 3)
    np.testing.assert_array_equal(segments[:, 0], points)
    np.testing.assert_array_equal(segments[-1, 1], points[0])
    assert closed_path_segments(points[:1]).shape == (0, 2, 3)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        closed_path_segments(np.zeros((4, 2)))


def test_open_path_has_one_segment_fewer_than_points() -> None:
    points = np.arange(12.0).reshape(4, 3)
    segments = open_path_segments(points)
    assert segments.shape == (3, 2, 3)
    np.testing.assert_array_equal(segments[1], points[1:3])


def test_trace_fades_from_now_to_one_cycle_ago() -> None:
    colours = fading_colors(np.array([[0.0, 5.0], [10.0, 20.0]]), window=10.0)
    assert colours.dtype == np.uint8
    np.testing.assert_array_equal(colours[0, 0], np.round(TRACE_RGB))
    np.testing.assert_array_equal(colours[1, 0], np.round(TRACE_OLD_RGB))
    np.testing.assert_array_equal(colours[1, 1], np.round(TRACE_OLD_RGB))  # older: clipped
    np.testing.assert_array_equal(colours[0, 1], np.round((TRACE_RGB + TRACE_OLD_RGB) / 2))


@given(st.lists(st.floats(0.0, 0.2), min_size=2, max_size=300),
       st.floats(0.5, 20.0))
def test_trace_keeps_exactly_the_last_window(steps: list[float], period: float) -> None:
    trace = EndEffectorTrace(server=None)  # segments() never touches the server
    t = 0.0
    for k, dt in enumerate(steps):
        t += dt
        trace.append(t, np.array([k, 0.0, 0.0]))
    all_times = np.cumsum(steps)
    segments, colours = trace.segments(period)
    times = np.array(trace._times)
    # exactly the points no older than one window before the newest are kept
    np.testing.assert_array_equal(times, all_times[all_times >= all_times[-1] - period])
    assert segments.shape == (max(0, times.size - 1), 2, 3) and colours.shape == segments.shape


def test_trace_restarts_when_time_goes_back() -> None:
    trace = EndEffectorTrace(server=None)
    for t in (1.0, 2.0, 3.0):
        trace.append(t, np.zeros(3))
    trace.append(0.5, np.ones(3))
    assert list(trace._times) == [0.5]
    assert trace.segments(10.0)[0].shape == (0, 2, 3)
    assert EndEffectorTrace.window(None) > 0 and EndEffectorTrace.window(7.0) == 7.0


# ---------------------------------------------------------------- panels helpers
def test_fraction_of_limits_is_plus_minus_one_at_the_limits() -> None:
    from cpg import JointLimits

    limits = JointLimits(lower=[-2.0, 0.0], upper=[2.0, 1.0], max_velocity=[1.0, 0.5])
    position, velocity = fraction_of_limits(np.array([2.0, 0.0]), np.array([-1.0, 0.25]), limits)
    np.testing.assert_allclose(position, [1.0, -1.0])
    np.testing.assert_allclose(velocity, [-1.0, 0.5])


@given(st.integers(0, 2000), st.integers(1, 300))
def test_decimate_keeps_newest_and_at_most_the_limit(count: int, most: int) -> None:
    index = decimate(count, most)
    assert len(index) <= most
    if count <= most:
        np.testing.assert_array_equal(index, np.arange(count))
    if count:
        assert index[-1] == count - 1 and np.all(np.diff(index) > 0) and index[0] >= 0


def test_history_keeps_the_window_and_restarts_on_time_going_back() -> None:
    history = History(window_s=1.0)
    for k in range(30):
        history.append(0.1 * k, np.array([k, -k]))
    t, rows = history.arrays()
    assert t[0] >= t[-1] - 1.0 - 1e-12 and rows.shape == (t.size, 2)
    history.append(0.0, np.array([7.0, 7.0]))
    t, rows = history.arrays()
    assert t.tolist() == [0.0] and rows.tolist() == [[7.0, 7.0]]


# ---------------------------------------------------------------- controls helpers
@given(st.floats(0.01, 100.0), st.one_of(st.none(), st.floats(1.0, 60.0)))
def test_slider_starts_strictly_above_t_min_on_the_step_grid(t_min: float, nominal: float | None) -> None:
    low, high = slider_bounds(t_min, nominal)
    assert low > t_min
    assert low - t_min <= PERIOD_STEP + 1e-9
    assert math.isclose(round(low / PERIOD_STEP) * PERIOD_STEP, low, abs_tol=1e-9)
    assert high > low


def test_display_names() -> None:
    assert display_name("vertical_circle") == "vertical circle"
    assert display_name("centre") == "centre"


# ---------------------------------------------------------------- state view
def test_program_view_of_each_state() -> None:
    entries = paper_rehabilitation_program("h", "v", "c")
    assert program_view({"state": "none", "entries": []}) == {
        "state": "none", "active": False, "fraction": 0.0, "text": ""}
    running = program_view({"state": "running", "entries": entries, "next_index": 2,
                            "elapsed": 30.0, "next_t": 48.0})
    assert running["active"] and running["fraction"] == pytest.approx(0.3)
    assert "step 2 of 5" in running["text"] and "h at 7 s" in running["text"]
    assert "48 s" in running["text"]
    done = program_view({"state": "finished", "entries": entries, "next_index": 5, "elapsed": 100.0})
    assert not done["active"] and done["fraction"] == 1.0 and "finished" in done["text"]
    cancelled = program_view({"state": "cancelled", "entries": entries, "next_index": 1,
                              "elapsed": 3.0})
    assert "cancelled after 1 of 5" in cancelled["text"]


# ---------------------------------------------------------------- with the real controller
@pytest.fixture()
def controller(tmp_path: Path) -> Iterator[object]:
    from server.config import Settings
    from server.controller import Controller

    ctl = Controller(Settings(history_path=tmp_path / "history.sqlite3", console=False,
                              simulate=False))
    try:
        yield ctl
    finally:
        ctl.stop()


def test_paper_program_is_accepted_by_the_controller(controller: object) -> None:
    program = paper_rehabilitation_program("horizontal_circle", "vertical_circle", "centre")
    assert [(e["t"], e["period"]) for e in program] == [
        (0.0, 10.0), (26.0, 7.0), (48.0, 7.0), (72.0, 15.0), (100.0, None)]
    result = controller.start_program(program, client="test")
    assert result["accepted"] and controller.program_status()["state"] == "running"
    assert controller.state()["motion"] == "horizontal_circle"


def test_state_view_reads_the_controller_state(controller: object) -> None:
    controller.command(motion="vertical_circle", period=8.0, client="test")
    view = StateView.from_state(controller.state(), controller.program_status())
    assert (view.motion, view.period, view.held) == ("vertical_circle", 8.0, False)
    assert view.gamma == controller.robot.gains.gamma and view.timing
    assert isinstance(view.converged, bool) and view.lyapunov is not None
    controller.hold(client="test")
    held = StateView.from_state(controller.state(), controller.program_status())
    # while held the page shows what resume returns to
    assert (held.motion, held.period, held.held) == ("vertical_circle", 8.0, True)


def test_console_inputs_follow_commands_from_outside_the_page(controller: object) -> None:
    from web.console import Console

    controller.start()
    console = Console(controller, "127.0.0.1", 0)
    console.start()
    try:
        assert console.port > 0 and console.url.endswith(f":{console.port}/")
        controls = console.controls
        controller.command(motion="rounded_square", period=13.0, client="rest")
        wait_for(lambda: controls.motion.value == "rounded square", 5.0, "motion dropdown")
        wait_for(lambda: controls.period.value == 13.0, 5.0, "period number")
        assert controls.period_slider.value == 13.0
        t_min = controller.library.get("rounded_square").motion.t_min(controller.robot.limits)
        assert t_min < controls.period_slider.min <= t_min + PERIOD_STEP + 1e-9
        assert f"{t_min:.2f} s" in controls.t_min_text.content
        controller.set_mode(0.0, client="rest")
        wait_for(lambda: controls.mode.value == MODE_AS, 5.0, "mode dropdown")
        controller.set_mode(10.0, client="rest")
        wait_for(lambda: controls.mode.value == MODE_AOS, 5.0, "mode dropdown")
        controller.hold(client="rest")
        wait_for(lambda: controls.hold_button.disabled and not controls.resume_button.disabled,
                 5.0, "hold/resume buttons")
        controller.command(motion="centre", client="rest")  # a posture: no period to set
        wait_for(lambda: controls.period.disabled, 5.0, "period disabled for a posture")
        # the console thread moves the robot: frames are consumed and the trace grows
        wait_for(lambda: len(console.scene.trace._times) > 10, 5.0, "trace points")
        assert console.measured_rate_hz > 0
    finally:
        console.stop()
    console.stop()  # idempotent


def test_console_serves_another_robot(tmp_path: Path) -> None:
    """Nothing in the console is iiwa-specific: the panda (URDF with .dae meshes and gripper
    joints the CPG does not drive) loads, and its library fills the dropdown."""
    from server.config import Settings
    from server.controller import Controller
    from web.console import Console

    ctl = Controller(Settings(robot="panda", history_path=tmp_path / "h.sqlite3", console=False,
                              simulate=False))
    ctl.start()
    console = Console(ctl, "127.0.0.1", 0)
    try:
        console.start()
        assert list(console.controls.motion.options) == [display_name(n) for n in ctl.library.names]
        wait_for(lambda: len(console.scene.trace._times) > 10, 5.0, "trace points")
    finally:
        console.stop()
        ctl.stop()
