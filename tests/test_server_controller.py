"""The controller (the one command path) with a real runtime process, without HTTP: validation
in the API process, commands acknowledged across the process boundary with the loop sequence
number they took effect at, refusals from either side, the durable history, listeners."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from server.config import Settings
from server.controller import CommandError, Controller


def wait_until(predicate, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture(scope="module")
def ctl(tmp_path_factory):
    path = tmp_path_factory.mktemp("ctl") / "history.sqlite3"
    controller = Controller(Settings(history_path=path, console=False))
    controller.start()
    yield controller
    controller.stop()


def periodic(ctl) -> list[str]:
    return [m.name for m in ctl.motions.values() if m.kind == "periodic"]


def posture(ctl) -> str:
    return next(m.name for m in ctl.motions.values() if m.kind == "posture")


def test_the_runtime_is_another_process_publishing_frames(ctl):
    import os

    assert ctl.supervisor.pid not in (None, os.getpid())
    seq = ctl.latest().seq
    assert wait_until(lambda: ctl.latest().seq > seq + 50)
    assert ctl.latest().status in ("ok", "held")


def test_unknown_motion_lists_the_valid_names(ctl):
    with pytest.raises(CommandError) as err:
        ctl.command("no_such_motion", client="test")
    assert err.value.status_code == 422
    assert err.value.detail["valid"] == list(ctl.motions)
    for name in ctl.motions:
        assert name in err.value.message


def test_a_period_at_or_below_t_min_is_refused_stating_the_shortest_allowed(ctl):
    name = periodic(ctl)[0]
    t_min = ctl.motions[name].t_min
    assert t_min > 0
    for bad in (t_min * 0.5, t_min):
        with pytest.raises(CommandError) as err:
            ctl.command(name, bad, client="test")
        assert err.value.status_code == 422
        assert err.value.detail["t_min"] == pytest.approx(t_min)
        assert f"{t_min:.4g} s" in err.value.message and "shortest" in err.value.message


@pytest.mark.parametrize("period", [0.0, -1.0, float("nan"), float("inf"), 1e9, "7", True])
def test_malformed_or_out_of_range_periods_are_refused(ctl, period):
    with pytest.raises(CommandError) as err:
        ctl.command(periodic(ctl)[0], period, client="test")
    assert err.value.status_code == 422


def test_a_posture_takes_no_period_and_a_command_needs_something(ctl):
    with pytest.raises(CommandError, match="posture"):
        ctl.command(posture(ctl), 5.0, client="test")
    with pytest.raises(CommandError, match="needs"):
        ctl.command(client="test")


@pytest.mark.parametrize("gamma", [-1.0, float("nan"), 1e6, "x"])
def test_bad_gamma_is_refused(ctl, gamma):
    with pytest.raises(CommandError):
        ctl.set_mode(gamma, client="test")


def test_an_acknowledged_command_is_in_the_frames_from_the_seq_it_names(ctl):
    name = periodic(ctl)[1]
    result = ctl.command(name, 8.5, client="test")
    assert result.accepted and result.new.motion == name and result.new.period == 8.5
    frame = ctl.latest()
    assert frame.seq >= result.seq and frame.motion == name and frame.period == 8.5
    row = ctl.history_page(limit=1)["items"][0]
    assert row["kind"] == "command" and row["seq"] == result.seq and row["message"] == result.message


def test_switch_mode_hold_and_resume(ctl):
    name = periodic(ctl)[-1]
    ctl.command(name, 8.0, client="test")
    assert ctl.set_mode(0.0, client="test").new.gamma == 0.0
    assert ctl.state().mode == "AS"
    ctl.set_mode(10.0, client="test")
    held = ctl.hold(client="test")
    assert held.new.held and held.new.motion == "hold"
    assert ctl.hold(client="test").changed == []           # idempotent
    state = ctl.state()
    assert state.held and state.resume_motion == name and state.resume_period == 8.0
    resumed = ctl.resume(client="test")
    assert resumed.new.model_dump() == {"motion": name, "period": 8.0, "gamma": 10.0,
                                        "held": False, "station": "moving"}
    with pytest.raises(CommandError) as err:
        ctl.resume(client="test")
    assert err.value.status_code == 409


def test_a_period_while_holding_changes_what_resume_plays_and_the_arm_stays_held(ctl):
    name = periodic(ctl)[0]
    ctl.command(name, client="test")
    ctl.hold(client="test")
    result = ctl.command(period=9.0, client="test")
    assert result.new.held and "resume will play" in result.message
    time.sleep(0.2)
    state = ctl.state()
    assert state.held and state.motion == "hold" and state.resume_period == 9.0
    assert ctl.resume(client="test").new.model_dump() == {
        "motion": name, "period": 9.0, "gamma": state.gamma, "held": False,
        "station": "moving"}


def test_program_validation_names_the_entry(ctl):
    names = periodic(ctl)
    with pytest.raises(CommandError, match=r"entries\[1\].*before"):
        ctl.start_program([{"t": 5, "motion": names[0]}, {"t": 1, "motion": names[0]}], client="test")
    with pytest.raises(CommandError, match=r"entries\[2\].*unknown motion") as err:
        ctl.start_program([{"t": 0, "motion": names[0]}, {"t": 1, "period": 9},
                           {"t": 2, "motion": "bogus"}], client="test")
    assert err.value.detail["index"] == 2
    t_min = ctl.motions[names[0]].t_min
    with pytest.raises(CommandError, match="T_min") as err:
        ctl.start_program([{"t": 0, "motion": names[0], "period": t_min / 2}], client="test")
    assert err.value.detail["t_min"] == pytest.approx(t_min)
    with pytest.raises(CommandError, match="posture"):
        ctl.start_program([{"t": 0, "motion": posture(ctl)}, {"t": 1, "period": 5}], client="test")
    with pytest.raises(CommandError):
        ctl.start_program([], client="test")
    with pytest.raises(CommandError, match="unknown key"):
        ctl.start_program([{"t": 0, "motion": names[0], "speed": 3}], client="test")


def test_a_program_runs_is_paused_by_hold_and_can_be_cancelled(ctl):
    names = periodic(ctl)
    started = ctl.start_program([{"t": 0, "motion": names[0], "period": 10},
                                 {"t": 0.15, "period": 8}, {"t": 0.3, "motion": names[1]}],
                                client="test")
    assert started["program"]["state"] in ("running", "finished")
    assert wait_until(lambda: ctl.program_status().state == "finished")
    assert ctl.latest().motion == names[1]
    assert ctl.latest().period == ctl.motions[names[1]].nominal_period
    with pytest.raises(CommandError) as err:
        ctl.cancel_program(client="test")
    assert err.value.status_code == 409
    ctl.start_program([{"t": 0, "motion": names[0]}, {"t": 60, "motion": names[1]}], client="test")
    ctl.hold(client="test")
    assert ctl.program_status().state == "paused"
    ctl.resume(client="test")
    assert ctl.program_status().state == "running"
    cancelled = ctl.cancel_program(client="test")
    assert cancelled["program"]["state"] == "cancelled"
    assert cancelled["program"]["next_index"] == 1
    # a manual command cancels a running program too
    ctl.start_program([{"t": 0, "motion": names[0]}, {"t": 60, "motion": names[1]}], client="test")
    ctl.command(names[1], client="test")
    assert ctl.program_status().state == "cancelled"


def test_listeners_hear_accepted_commands_and_refusals_from_another_thread(ctl):
    events, threads = [], []

    def listener(event):
        events.append(event)
        threads.append(threading.current_thread().name)

    ctl.add_listener(listener)
    try:
        ctl.command(periodic(ctl)[0], 9.5, client="listener-test")
        with pytest.raises(CommandError):
            ctl.command("nope", client="listener-test")
        assert wait_until(lambda: len([e for e in events if e["client"] == "listener-test"]) >= 2)
    finally:
        ctl.remove_listener(listener)
    mine = [e for e in events if e["client"] == "listener-test"]
    assert [e["accepted"] for e in mine[:2]] == [True, False]
    assert mine[1]["status_code"] == 422
    assert set(threads) == {"icpg-events"}


def test_every_published_frame_is_finite_and_inside_the_limits(ctl):
    lim = ctl.limits
    names = periodic(ctl)
    frames = []
    for k in range(12):
        ctl.command(names[k % len(names)], ctl.motions[names[k % len(names)]].t_min * 1.05,
                    client="test")
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            frames.append(ctl.latest())
            time.sleep(0.001)
    q = np.array([f.q for f in frames])
    dq = np.array([f.dq for f in frames])
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
    assert np.all(q > lim.lower) and np.all(q < lim.upper)
    assert np.all(np.abs(dq) < lim.max_velocity)


def test_the_recording_comes_from_the_runtime_at_the_recording_rate(ctl):
    time.sleep(0.6)
    text = ctl.recording.to_csv(seconds=0.5)
    lines = text.strip().splitlines()
    assert lines[0].startswith("t,phase,motion,period,q_")
    t = np.array([float(line.split(",")[0]) for line in lines[1:]])
    step = 1 / ctl.settings.record_rate
    # (the exact spacing is checked on a runtime stepped in-process: tests/test_runtime.py)
    cells = np.floor(t / step + 1e-6)
    assert len(t) >= 5 and np.all(np.diff(cells) >= 1)     # at most one row per 10 ms cell


@pytest.mark.slow
def test_a_patients_limits_bound_every_frame_and_refuse_motions_naming_the_joint(tmp_path):
    ctl = Controller(Settings(history_path=tmp_path / "h.sqlite3", console=False))
    ctl.start()
    try:
        robot = ctl.robot_limits
        with pytest.raises(CommandError, match="below the robot's"):
            ctl.set_limits((robot.lower - 0.1).tolist(), robot.upper.tolist(),
                           robot.max_velocity.tolist(), client="test")
        with pytest.raises(CommandError, match="max_velocity"):
            ctl.set_limits(robot.lower.tolist(), robot.upper.tolist(),
                           (2 * robot.max_velocity).tolist(), client="test")
        q = ctl.latest().q
        lower, upper = q - 0.3, q + 0.3
        ctl.set_limits(lower.tolist(), upper.tolist(), (0.5 * robot.max_velocity).tolist(),
                       client="test")
        state = ctl.state()
        assert state.held and (state.limits_pending or state.limits_id == 1)
        if state.limits_pending:     # moving inside: a motion waits (409) or does not fit (422)
            with pytest.raises(CommandError) as err:
                ctl.command(periodic(ctl)[0], client="test")
            assert err.value.status_code in (409, 422)
        assert wait_until(lambda: not ctl.state().limits_pending, 20)
        assert ctl.state().limits_id == 1
        # the library circles leave this narrow band: refused, naming the joint and the value
        with pytest.raises(CommandError) as err:
            ctl.command(periodic(ctl)[0], client="test")
        assert err.value.status_code == 422 and "joint" in err.value.message
        # T_min is the patient's: half the speed limit, twice the shortest period
        name = periodic(ctl)[0]
        assert ctl.motions[name].t_min == pytest.approx(
            2 * ctl.motions[name].motion.t_min(robot), rel=1e-6)
        frames = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            frames.append(ctl.latest().q)
            time.sleep(0.002)
        later = np.array(frames[len(frames) // 2:])
        assert np.all(later > lower) and np.all(later < upper)
    finally:
        ctl.stop()


@pytest.mark.slow
def test_an_added_motion_is_playable_and_survives_a_runtime_restart(tmp_path):
    import cpg

    ctl = Controller(Settings(history_path=tmp_path / "h.sqlite3", console=False))
    ctl.start()
    try:
        base = ctl.motions[periodic(ctl)[0]].motion
        small = cpg.FourierMotion(base.offset, base.cos * 0.5, base.sin * 0.5, base.period,
                                  name="small_circle")
        info = ctl.add_motion(small, description="half size", client="test")
        assert info.name == "small_circle" and 0 < info.t_min < ctl.motions[periodic(ctl)[0]].t_min
        with pytest.raises(CommandError) as err:
            ctl.add_motion(small, description="again", client="test")
        assert err.value.status_code == 409
        result = ctl.command("small_circle", client="test")
        assert result.new.motion == "small_circle" and ctl.latest().motion == "small_circle"
        ctl.supervisor.kill()
        assert wait_until(lambda: ctl.supervisor.alive and ctl.supervisor.generation == 1, 60)
        assert ctl.state().resume_motion == "small_circle"
        assert ctl.resume(client="test").new.motion == "small_circle"
    finally:
        ctl.stop()
