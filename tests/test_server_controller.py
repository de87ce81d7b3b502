"""The controller (the single command path) with its loop running, without HTTP."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

import cpg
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


def test_unknown_motion_lists_the_valid_names(ctl):
    with pytest.raises(CommandError) as err:
        ctl.command("no_such_motion", client="test")
    assert err.value.status_code == 422
    assert err.value.detail["valid"] == list(ctl.motions)
    for name in ctl.motions:
        assert name in err.value.message


def test_a_period_at_or_below_t_min_is_refused_with_t_min(ctl):
    name = periodic(ctl)[0]
    t_min = ctl.motions[name].t_min
    assert t_min > 0
    for bad in (t_min * 0.5, t_min):
        with pytest.raises(CommandError) as err:
            ctl.command(name, bad, client="test")
        assert err.value.status_code == 422
        assert err.value.detail["t_min"] == pytest.approx(t_min)
        assert "T_min" in err.value.message
    # just above T_min is allowed
    result = ctl.command(name, t_min * 1.01, client="test")
    assert result["new"]["period"] == pytest.approx(t_min * 1.01)


@pytest.mark.parametrize("period", [math.nan, math.inf, -1.0, 0.0, "7", True, 1e9])
def test_malformed_or_out_of_range_periods_are_refused(ctl, period):
    with pytest.raises(CommandError) as err:
        ctl.command(periodic(ctl)[0], period, client="test")
    assert err.value.status_code == 422


def test_a_posture_takes_no_period_and_a_command_needs_something(ctl):
    with pytest.raises(CommandError, match="posture"):
        ctl.command(posture(ctl), 5.0, client="test")
    with pytest.raises(CommandError, match="needs"):
        ctl.command(client="test")


@pytest.mark.parametrize("gamma", [-0.1, math.nan, math.inf, 1e6])
def test_bad_gamma_is_refused(ctl, gamma):
    with pytest.raises(CommandError) as err:
        ctl.set_mode(gamma, client="test")
    assert err.value.status_code == 422


def test_switch_mode_hold_and_resume(ctl):
    name = periodic(ctl)[-1]
    ctl.command(name, 8.0, client="test")
    assert ctl.set_mode(0.0, client="test")["new"]["gamma"] == 0.0
    assert ctl.state()["mode"] == "AS"
    ctl.set_mode(10.0, client="test")
    held = ctl.hold(client="test")
    assert held["new"]["held"] and held["new"]["motion"] == "hold"
    assert ctl.hold(client="test")["changed"] == []           # idempotent
    assert wait_until(lambda: ctl.latest().motion == "hold")
    state = ctl.state()
    assert state["held"] and state["resume_motion"] == name and state["resume_period"] == 8.0
    resumed = ctl.resume(client="test")
    assert resumed["new"] == {"motion": name, "period": 8.0, "gamma": 10.0, "held": False}
    with pytest.raises(CommandError) as err:
        ctl.resume(client="test")
    assert err.value.status_code == 409


def test_a_period_alone_while_holding_resumes_the_held_motion_at_that_period(ctl):
    name = periodic(ctl)[0]
    ctl.command(name, client="test")
    ctl.hold(client="test")
    result = ctl.command(period=9.0, client="test")
    assert result["new"] == {"motion": name, "period": 9.0, "gamma": ctl.state()["gamma"], "held": False}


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


def test_a_program_runs_on_cpg_time_and_can_be_cancelled(ctl):
    names = periodic(ctl)
    started = ctl.start_program([{"t": 0, "motion": names[0], "period": 10},
                                 {"t": 0.15, "period": 8}, {"t": 0.3, "motion": names[1]}],
                                client="test")
    assert started["program"]["state"] in ("running", "finished")
    assert wait_until(lambda: ctl.program_status()["state"] == "finished")
    assert ctl.latest().motion == names[1]
    assert ctl.latest().period == ctl.motions[names[1]].nominal_period
    with pytest.raises(CommandError) as err:
        ctl.cancel_program(client="test")
    assert err.value.status_code == 409
    ctl.start_program([{"t": 0, "motion": names[0]}, {"t": 60, "motion": names[1]}], client="test")
    cancelled = ctl.cancel_program(client="test")
    assert cancelled["program"]["state"] == "cancelled"
    assert cancelled["program"]["next_index"] == 1
    # a manual command cancels a running program too
    ctl.start_program([{"t": 0, "motion": names[0]}, {"t": 60, "motion": names[1]}], client="test")
    ctl.command(names[1], client="test")
    assert ctl.program_status()["state"] == "cancelled"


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


def test_a_fault_in_the_loop_holds_the_output_and_degrades_health(tmp_path):
    ctl = Controller(Settings(history_path=tmp_path / "h.sqlite3", console=False, fault_hold_s=0.5))
    ctl.start()
    try:
        assert wait_until(lambda: ctl.latest().seq > 50)
        osc = ctl._osc
        real_step = osc.step

        def broken_step():
            raise RuntimeError("injected fault")

        osc.step = broken_step                       # fault injection into the real loop
        assert wait_until(lambda: ctl.health()["status"] == "degraded")
        held_q = ctl.latest().q.copy()
        time.sleep(0.1)
        frame = ctl.latest()
        assert ctl.loop.alive
        assert np.array_equal(frame.q, held_q)       # the last valid output is held
        assert np.all(frame.dq == 0) and np.all(np.isfinite(frame.q))
        health = ctl.health()
        assert "injected fault" in health["reasons"][0] and health["faults"] > 10

        osc.step = lambda: cpg.StepStatus.NONFINITE  # a non-OK status is a fault too
        time.sleep(0.05)
        assert "NONFINITE" in ctl.health()["last_fault"]["message"]

        osc.step = real_step                         # recovery: the loop carries on
        t_before = ctl.latest().t
        assert wait_until(lambda: ctl.latest().t > t_before + 0.1)
        assert wait_until(lambda: ctl.health()["status"] == "ok", timeout=3.0)
        assert ctl.command(periodic(ctl)[0], client="test")["accepted"]
    finally:
        ctl.stop()


def test_converged_turns_true_once_the_lyapunov_value_is_below_the_threshold(tmp_path):
    ctl = Controller(Settings(history_path=tmp_path / "h.sqlite3", console=False, simulate=False))
    try:
        ctl.command(periodic(ctl)[0], client="test")     # loop not started: applied directly
        state = ctl.state()
        assert not state["converged"] and state["lyapunov"] > state["converged_threshold"]
        for _ in range(30):                              # 15 s of CPG time, as the loop would
            ctl._tick(500)
        state = ctl.state()
        assert state["converged"] and state["lyapunov"] < state["converged_threshold"]
        assert state["time"] == pytest.approx(15.0, abs=0.01)
    finally:
        ctl.stop()


@pytest.mark.parametrize("blend", [0.0, 0.5])
def test_a_blended_switch_keeps_the_acceleration_reference_continuous(tmp_path, blend):
    ctl = Controller(Settings(history_path=tmp_path / "h.sqlite3", console=False, simulate=False,
                              switch_blend_s=blend))
    try:
        names = periodic(ctl)
        ctl.command(names[0], client="test")
        ctl._tick(3000)                                   # 3 s on the first motion
        ddq = []
        for k in range(200):
            if k == 100:
                ctl.command(names[1], ctl.motions[names[1]].t_min * 1.2, client="test")
            ctl._tick(1)
            ddq.append(ctl.latest().ddq)
        jumps = np.abs(np.diff(np.array(ddq), axis=0)).max(axis=1)
        at_switch, elsewhere = jumps[98:102].max(), np.delete(jumps, range(98, 102)).max()
        if blend:
            assert at_switch < 3 * elsewhere + 1e-3       # no jump in ddq
        else:
            assert at_switch > 10 * elsewhere             # the paper's switch: ddq jumps
    finally:
        ctl.stop()
