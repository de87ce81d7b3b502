"""Tests of the console's parts without a browser: geometry and colour helpers, the state view,
the period bounds and parsing, the words, the event feed, the websocket gate's checks, the paper's
program (accepted by the real controller), and a real console serving a real controller (the
shared status and feed follow commands made outside the page)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.console_support import wait_for
from web import words
from web.auth import ConsoleGate, clean_name
from web.control_lock import ControlLock, Tab
from web.library_view import paper_rehabilitation_program
from web.periods import PERIOD_STEP, format_period, parse_period, slider_bounds
from web.feed import Feed, FeedItem
from web.words import display_name
from web.panels import History, decimate, fraction_of_limits
from web.scene import (TRACE_OLD_RGB, TRACE_RGB, EndEffectorTrace, closed_path_segments,
                       fading_colors, open_path_segments)
from web.state_view import StateView, as_mapping, program_view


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


def test_slider_reaches_a_longer_period_set_elsewhere() -> None:
    low, high = slider_bounds(3.3, 10.0, current=45.0)
    assert high == 45.0 and low == pytest.approx(3.4)
    assert slider_bounds(3.3, 10.0, current=12.0)[1] == 30.0


def test_typed_periods_are_read_as_written_never_rewritten() -> None:
    assert parse_period("1e3") == 1000.0  # not 13
    assert parse_period(" 7,5 ") == 7.5 and parse_period("12 s") == 12.0
    assert parse_period("abc") is None and parse_period("") is None
    assert math.isinf(parse_period("inf"))  # the service refuses it with its reason
    assert format_period(12.0) == "12" and format_period(7.25) == "7.25" and format_period(None) == ""


def test_display_names_and_words() -> None:
    assert display_name("vertical_circle") == "vertical circle"
    assert display_name("centre") == "centre"
    assert words.joint_labels([f"lbr_iiwa_joint_{i}" for i in range(1, 8)]) == [
        f"joint {i}" for i in range(1, 8)]
    assert words.joint_labels(["panda_joint1", "panda_joint2"]) == ["panda joint1", "panda joint2"]
    assert words.mode_text(0.0) == "follow the timing" and words.mode_text(10.0) == "follow the shape"
    assert words.settled_text(True) == "settled on the path"
    # a 10 cm circle (0.314 m) in 10 s: the hand moves about 3 cm/s
    circle = np.stack([0.05 * np.cos(np.linspace(0, 2 * np.pi, 400, endpoint=False)),
                       0.05 * np.sin(np.linspace(0, 2 * np.pi, 400, endpoint=False)),
                       np.zeros(400)], axis=1)
    length = words.path_length_m(circle)
    assert length == pytest.approx(np.pi * 0.1, rel=1e-3)
    assert words.hand_speed_cm_s(length, 10.0) == pytest.approx(3.14, rel=1e-2)
    assert "hand about 3 cm/s" in words.period_text(10.0, length)
    assert "Fastest safe period: **3.4 s**" in words.fastest_safe_text(3.33, length)
    assert words.who("console Ann Lee from 10.0.0.2:5111") == "Ann Lee (console, 10.0.0.2)"
    assert words.who("http 127.0.0.1:4242 (bed 3)") == "bed 3 (REST, 127.0.0.1)"
    assert words.who("http 127.0.0.1:4242") == "REST client 127.0.0.1"


def test_control_lock_has_one_holder() -> None:
    """One holder at a time, handed over with the holder's consent (every case of the
    handover: tests/test_console_handover.py)."""
    lock = ControlLock()
    ann, bob = Tab(1, "Ann", "127.0.0.1:1"), Tab(2, "Bob", "127.0.0.1:2")
    assert lock.holder is None and not lock.holds(ann)
    assert lock.ask(ann).handover.previous is None and lock.holds(ann)
    assert lock.ask(bob).outcome == "pending" and lock.holds(ann) and not lock.holds(bob)
    assert lock.accept(ann).previous == ann and lock.holds(bob) and not lock.holds(ann)
    assert not lock.release(ann).held and lock.holds(bob)
    assert lock.release(bob).held and lock.holder is None
    assert ann.client == "console Ann from 127.0.0.1:1"


# ---------------------------------------------------------------- feed
def test_feed_says_who_when_and_what() -> None:
    feed = Feed(size=3)
    feed.add(FeedItem.from_event({"kind": "command", "accepted": True, "status_code": 200,
                                  "client": "console Ann from 127.0.0.1:5000",
                                  "request": {"period": 8.0}, "message": "period 10 -> 8",
                                  "new": {"motion": "horizontal_circle", "period": 8.0,
                                          "held": False}, "ts": 0.0}))
    feed.add(FeedItem.from_event({"kind": "command", "accepted": False, "status_code": 422,
                                  "client": "http 127.0.0.1:4000 (tablet)",
                                  "request": {"period": 1.0}, "message": "period below T_min",
                                  "ts": 1.0}))
    first, second = feed.items()[1], feed.items()[0]  # newest first
    assert first.who == "Ann (console, 127.0.0.1)" and first.what == "horizontal circle at 8 s"
    assert second.who == "tablet (REST, 127.0.0.1)" and not second.accepted
    assert second.what == "refused: period 1 s: period below T_min"
    text = feed.markdown()
    assert text.index("tablet") < text.index("Ann") and "(422)" in text
    assert "T\\_min" in text  # user text is escaped, not read as markdown
    for k in range(5):
        feed.add(FeedItem(ts=2.0 + k, who="x", what=str(k), accepted=True))
    assert len(feed.items()) == 3 and feed.items()[0].what == "4"


# ---------------------------------------------------------------- the gate
def _upgrade(host: str, origin: str | None, cookie: str | None = None) -> object:
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    headers = Headers({"Host": host, "Upgrade": "websocket"})
    if origin is not None:
        headers["Origin"] = origin
    if cookie is not None:
        headers["Cookie"] = cookie
    return Request("/", headers)


def test_gate_refuses_foreign_origins_and_rebound_hosts() -> None:
    refusals: list[tuple] = []
    gate = ConsoleGate(None, on_refusal=lambda *args: refusals.append(args))
    ok, visitor = gate.check_websocket(_upgrade("127.0.0.1:8080", "http://127.0.0.1:8080"), "a:1")
    assert ok is None and visitor.address == "a:1"
    for host, origin in (("127.0.0.1:8080", "http://evil.example"),  # another page
                         ("127.0.0.1:8080", None),                   # no Origin at all
                         ("127.0.0.1:8080", "http://127.0.0.1:9999"),  # another port
                         ("evil.example:8080", "http://evil.example:8080")):  # DNS rebinding
        refusal, _ = gate.check_websocket(_upgrade(host, origin), "a:1")
        assert refusal is not None and refusal.status_code == 403, (host, origin)
    assert len(refusals) == 4 and all(r[1] == 403 and r[0] == "console from a:1" for r in refusals)
    proxied = ConsoleGate(None, allowed_origins=["https://console.clinic.example"])
    ok, _ = proxied.check_websocket(_upgrade("console.clinic.example", "https://console.clinic.example"), "b:2")
    assert ok is None


def test_gate_needs_the_login_cookie_with_a_token() -> None:
    gate = ConsoleGate("s3cret", cookie_name="icpg_console_1")
    own = ("127.0.0.1:1", "http://127.0.0.1:1")
    refusal, _ = gate.check_websocket(_upgrade(*own), "a:1")
    assert refusal is not None and refusal.status_code == 401
    assert gate.login("wrong", "Ann") is None
    sid = gate.login("s3cret", "Ann <b>*Lee*</b>")
    assert sid
    ok, visitor = gate.check_websocket(_upgrade(*own, cookie=f"icpg_console_1={sid}"), "a:1")
    assert ok is None and visitor.name == "Ann bLee/b"
    refusal, _ = gate.check_websocket(_upgrade(*own, cookie="icpg_console_1=forged"), "a:1")
    assert refusal is not None and refusal.status_code == 401
    assert clean_name("  x\n y  ") == "x y" and len(clean_name("a" * 100)) == 40


# ---------------------------------------------------------------- state view
def test_program_view_of_each_state() -> None:
    entries = paper_rehabilitation_program("h", "v", "c")
    paused = program_view({"state": "paused", "entries": entries, "next_index": 2,
                           "elapsed": 30.0, "next_t": 48.0})
    assert paused["active"] and "paused" in paused["text"] and "step 2 of 5" in paused["text"]
    assert program_view({"state": "none", "entries": []}) == {
        "state": "none", "active": False, "fraction": 0.0, "text": "", "sets": False}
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
    ctl.start()
    try:
        yield ctl
    finally:
        ctl.stop()


def test_paper_program_is_accepted_by_the_controller(controller: object) -> None:
    program = paper_rehabilitation_program("horizontal_circle", "vertical_circle", "centre")
    assert [(e["t"], e["period"]) for e in program] == [
        (0.0, 10.0), (26.0, 7.0), (48.0, 7.0), (72.0, 15.0), (100.0, None)]
    result = controller.start_program(program, client="test")
    assert as_mapping(result)["accepted"]
    assert as_mapping(controller.program_status())["state"] == "running"
    assert as_mapping(controller.state())["motion"] == "horizontal_circle"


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


def test_console_status_and_feed_follow_commands_from_outside_the_page(controller: object) -> None:
    from web.console import Console

    console = Console(controller, "127.0.0.1", 0)
    console.start()
    try:
        assert console.port > 0 and console.url.endswith(f":{console.port}/")
        panels = console.panels
        controller.command(motion="rounded_square", period=13.0, client="http 127.0.0.1:9 (desk)")
        wait_for(lambda: "rounded square at 13.0 s" in panels.status_text.content, 5.0,
                 "status line")
        wait_for(lambda: "desk (REST, 127.0.0.1)" in panels.feed_text.content, 5.0, "feed line")
        with pytest.raises(Exception):
            controller.command(period=0.5, client="http 127.0.0.1:9 (desk)")
        wait_for(lambda: "refused" in panels.feed_text.content, 5.0, "refusal in the feed")
        controller.set_mode(0.0, client="rest")
        wait_for(lambda: "follow the timing" in panels.status_text.content, 5.0, "mode words")
        controller.hold(client="rest")
        wait_for(lambda: "STOPPED" in panels.status_text.content, 5.0, "stopped state")
        # new bounds: the arm settles into them, then the station is still (nothing to resume)
        controller.reset_limits(client="rest")
        wait_for(lambda: panels.status_text.content.startswith("### Still\nThe arm holds its "
                                                               "posture; nothing moves until"),
                 15.0, "still after new limits")
        assert "Resume" not in panels.status_text.content
        assert "Loop timing, last 10 s" in panels.engineer_text.content
        # the console thread moves the robot: frames are consumed and the trace grows
        wait_for(lambda: len(console.scene.trace._times) > 10, 5.0, "trace points")
        assert console.measured_rate_hz > 0
    finally:
        console.stop()
    console.stop()  # idempotent


@pytest.mark.slow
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
        assert [m.name for m in console._context.motions] == list(ctl.library.names)
        assert console.panels.joint_labels == words.joint_labels(ctl.robot.joint_names)
        wait_for(lambda: len(console.scene.trace._times) > 10, 5.0, "trace points")
    finally:
        console.stop()
        ctl.stop()


def test_console_socket_limits_message_size_and_refuses_foreign_pages(controller: object) -> None:
    """A browser message over the limit closes that connection (1009) and the service goes on;
    a websocket from another page's Origin never opens."""
    import viser
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    from web.console import Console

    console = Console(controller, "127.0.0.1", 0, max_message_bytes=64 * 1024)
    console.start()
    try:
        url = console.url.replace("http://", "ws://")
        protocol = [f"viser-v{viser.__version__}"]
        with pytest.raises(InvalidStatus) as refused:
            connect(url, origin="http://evil.example", subprotocols=protocol, open_timeout=10)
        assert refused.value.response.status_code == 403
        with connect(url, origin=console.url.rstrip("/"), subprotocols=protocol,
                     open_timeout=10) as ws:
            with pytest.raises(ConnectionClosed) as closed:
                ws.send(b"\0" * (1024 * 1024))
                for _ in range(1000):  # the server closes; reading shows how
                    ws.recv(timeout=10)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
        assert as_mapping(controller.health())["status"] in ("ok", "degraded")
        controller.command(period=9.0, client="test")  # the service still answers
    finally:
        console.stop()


def test_console_on_a_taken_port_raises(controller: object) -> None:
    import socket

    from web.console import Console

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        console = Console(controller, "127.0.0.1", taken.getsockname()[1])
        with pytest.raises(RuntimeError, match="taken"):
            console.start()
        console.stop()
