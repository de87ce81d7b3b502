"""The runtime (server.runtime.tick.Runtime) stepped in this process: commands applied at
the next tick, programs paused by a hold, faults held, convergence, blended switches, and every
frame published through the shared memory inside the limits."""

from __future__ import annotations

import numpy as np
import pytest

import cpg
from server.config import Settings
from server.runtime.commands import (Ack, CancelProgram, Hold, ProgramEntry, Resume,
                                     RuntimeEvent, SetGamma, StartProgram, SwitchMotion)
from server.runtime.shared import FLAG_FAULT, FLAG_HELD, HOLD_ID
from tests.runtime_support import InProcessRuntime


@pytest.fixture
def rt(tmp_path):
    runtime = InProcessRuntime(Settings(console=False, simulate=False,
                                        history_path=tmp_path / "h.sqlite3"))
    yield runtime
    runtime.close()


def acks(rt) -> list[Ack]:
    return [m for m in rt.messages() if isinstance(m, Ack)]


def periodic(rt) -> list[str]:
    return [n for n in rt.names if "circle" in n]


def test_a_command_is_applied_at_the_next_tick_and_acknowledged_with_its_seq(rt):
    rt.tick(1, 10)
    name = periodic(rt)[1]
    command = SwitchMotion(id=rt.next_id(), motion=rt.id(name), period=8.0)
    rt.send(command)
    assert rt.reader.latest().frame.motion != name          # nothing before the tick
    rt.tick()
    [ack] = acks(rt)
    # the acknowledgement names the first frame that shows the change (sent once it is out)
    assert ack.id == command.id and ack.accepted and ack.seq == 11
    snap = rt.reader.latest()
    assert snap.frame.motion == name and snap.frame.period == 8.0 and snap.applied == command.id
    assert snap.frame.seq == ack.seq and snap.frame.t == pytest.approx(ack.t)


def test_a_burst_of_commands_is_applied_a_few_per_tick_in_the_order_sent(rt):
    from server.runtime.tick import MAX_COMMANDS_PER_TICK
    rt.tick(1, 10)
    name = periodic(rt)[0]
    commands = [SwitchMotion(id=rt.next_id(), motion=rt.id(name), period=8.0 + 0.1 * k)
                for k in range(3 * MAX_COMMANDS_PER_TICK + 1)]
    for command in commands:
        rt.send(command)
    rt.tick(1, 4)
    answered = acks(rt)
    assert [a.id for a in answered] == [c.id for c in commands]       # in the order sent
    per_tick = [sum(1 for a in answered if a.seq == seq) for seq in sorted({a.seq for a in answered})]
    assert per_tick == [MAX_COMMANDS_PER_TICK] * 3 + [1]              # a few per tick
    assert rt.reader.latest().frame.period == pytest.approx(commands[-1].period)


def test_hold_pauses_a_program_and_resume_continues_it_where_it_paused(rt):
    a, b = (rt.id(n) for n in periodic(rt)[:2])
    rt.send(StartProgram(id=rt.next_id(), entries=(ProgramEntry(0.0, a, 10.0),
                                                    ProgramEntry(0.5, b, 9.0))))
    rt.tick(1, 200)                                         # 0.2 s of program time
    rt.send(Hold(id=rt.next_id()))
    rt.tick(1, 1000)                                        # 1 s held: the program waits
    snap = rt.reader.latest()
    assert snap.held and snap.frame.motion == "hold"
    assert snap.program_state == "paused" and snap.program_index == 1
    assert snap.program_elapsed == pytest.approx(0.2, abs=2e-3)
    # a command while held changes what Resume plays, nothing moves
    q_held = snap.frame.q.copy()
    rt.send(SwitchMotion(id=rt.next_id(), motion=a, period=12.0, cancel_program=False))
    rt.tick(1, 5)
    snap = rt.reader.latest()
    assert snap.held and snap.resume_period == 12.0
    assert np.abs(snap.frame.q - q_held).max() < 1e-3
    rt.send(Resume(id=rt.next_id()))
    rt.tick(1, 250)                                         # program time 0.45 s
    snap = rt.reader.latest()
    assert not snap.held and snap.program_state == "running" and snap.frame.period == 12.0
    rt.tick(1, 100)                                         # program time passes 0.5 s
    snap = rt.reader.latest()
    assert snap.program_state == "finished" and snap.frame.motion == periodic(rt)[1]
    kinds = [m.kind for m in rt.messages() if isinstance(m, RuntimeEvent)]
    assert kinds.count("program_step") == 2 and "program_end" in kinds


def test_resume_when_not_holding_and_cancel_without_a_program_are_refused(rt):
    rt.send(Resume(id=rt.next_id()))
    rt.send(CancelProgram(id=rt.next_id(), reason="test"))
    rt.tick()
    refused = acks(rt)
    assert [(a.accepted, a.status_code) for a in refused] == [(False, 409), (False, 409)]
    assert "not stopped" in refused[0].message


def test_a_fault_holds_the_last_valid_output_and_is_flagged_and_reported(rt):
    """A loop fault keeps the last valid output on that tick, and the station holds it from
    then on (`still`, as after any fault): nothing plays on by itself."""
    rt.tick(1, 50)
    assert rt.reader.latest().station == "moving"
    osc = rt.runtime.osc
    real_step = osc.step
    osc.step = lambda: (_ for _ in ()).throw(RuntimeError("injected fault"))
    q_before = rt.reader.latest().frame.q.copy()
    rt.tick(1, 20)
    snap = rt.reader.latest()
    assert snap.flags & FLAG_FAULT and snap.frame.status == "fault"
    assert np.array_equal(snap.frame.q, q_before) and not snap.frame.dq.any()
    faults = [m for m in rt.messages() if isinstance(m, RuntimeEvent) and m.kind == "fault"]
    assert len(faults) == 1 and "injected fault" in faults[0].message   # rate-limited report
    osc.step = lambda: cpg.StepStatus.NONFINITE
    rt.tick()
    assert rt.reader.latest().flags & FLAG_FAULT
    osc.step = real_step
    rt.tick(1, 5)
    snap = rt.reader.latest()
    assert not snap.flags & FLAG_FAULT and snap.frame.status == "held"
    assert snap.station == "still" and snap.held and snap.resume_motion is None
    assert np.isfinite(snap.frame.q).all()
    assert np.abs(snap.frame.q - q_before).max() < 1e-3      # it holds where the fault caught it


def test_the_lyapunov_value_falls_below_the_threshold_and_time_counts_steps(rt):
    rt.send(SwitchMotion(id=rt.next_id(), motion=rt.id(periodic(rt)[0]), period=10.0))
    rt.tick(500, 30)                                        # 15 s of CPG time
    frame = rt.reader.latest().frame
    assert frame.lyapunov < rt.runtime.settings.converged_threshold
    assert frame.t == pytest.approx(15.0, abs=0.01)


@pytest.mark.parametrize("blend", [0.0, 0.5])
def test_a_blended_switch_keeps_the_acceleration_reference_continuous(tmp_path, blend):
    rt = InProcessRuntime(Settings(console=False, simulate=False, switch_blend_s=blend,
                                   history_path=tmp_path / "h.sqlite3"))
    try:
        names = periodic(rt)
        rt.tick(1, 3000)
        ddq = []
        for k in range(200):
            if k == 100:
                rt.send(SwitchMotion(id=rt.next_id(), motion=rt.id(names[1]), period=5.0))
            rt.tick()
            ddq.append(rt.reader.latest().frame.ddq)
        jumps = np.abs(np.diff(np.array(ddq), axis=0)).max(axis=1)
        at_switch, elsewhere = jumps[98:102].max(), np.delete(jumps, range(98, 102)).max()
        if blend:
            assert at_switch < 3 * elsewhere + 1e-3
        else:
            assert at_switch > 10 * elsewhere
    finally:
        rt.close()


def test_every_frame_is_finite_and_inside_the_limits_under_random_switches(rt):
    rng = np.random.default_rng(7)
    lim = rt.runtime.limits
    names = periodic(rt)
    qs, dqs = [], []
    for k in range(40):
        name = names[rng.integers(len(names))]
        kind = rng.integers(4)
        if kind == 0:
            rt.send(Hold(id=rt.next_id()))
        elif kind == 1:
            rt.send(Resume(id=rt.next_id()))
        elif kind == 2:
            rt.send(SetGamma(id=rt.next_id(), gamma=float(rng.choice([0.0, 10.0]))))
        else:
            t_min = rt.runtime.motions[rt.id(name)].t_min(lim)
            rt.send(SwitchMotion(id=rt.next_id(), motion=rt.id(name),
                                 period=float(t_min * rng.uniform(1.02, 3.0))))
        for _ in range(25):
            rt.tick()
            frame = rt.reader.latest().frame
            qs.append(frame.q)
            dqs.append(frame.dq)
    q, dq = np.array(qs), np.array(dqs)
    assert np.isfinite(q).all() and np.isfinite(dq).all()
    assert (q > lim.lower).all() and (q < lim.upper).all()
    assert (np.abs(dq) < lim.max_velocity).all()


def test_a_recovered_runtime_holds_the_posture_it_is_given(tmp_path):
    from server.runtime.commands import InitialState, Setpoint

    q = (0.3, -0.4, 0.2, -1.0, 0.1, 0.5, -0.2)
    rt = InProcessRuntime(Settings(console=False, simulate=False,
                                   history_path=tmp_path / "h.sqlite3"),
                          initial=InitialState(position=q, velocity=(0.0,) * 7,
                                               setpoint=Setpoint(HOLD_ID, None, 10.0, held=True),
                                               resume=Setpoint(0, 10.0, 10.0), recovered=True))
    try:
        rt.tick(1, 500)
        snap = rt.reader.latest()
        assert snap.held and snap.recovered and snap.flags & FLAG_HELD
        assert np.abs(snap.frame.q - np.array(q)).max() < 1e-6
        assert snap.resume_motion == rt.names[0]
    finally:
        rt.close()


def test_new_limits_take_effect_only_once_the_arm_is_inside_them_and_bound_every_frame(rt):
    from server.runtime.commands import SetLimits
    from server.runtime.shared import FLAG_LIMITS_PENDING

    rt.tick(1, 3000)                                        # playing the first circle
    q = rt.reader.latest().frame.q
    # a patient's range: a narrow band around a posture away from the current one
    centre = q + np.array([0.25, -0.2, 0.15, 0.2, -0.1, 0.1, 0.0])
    lower, upper = centre - 0.1, centre + 0.1
    vmax = 0.5 * rt.runtime.limits.max_velocity
    rt.send(SetLimits(id=rt.next_id(), limits_id=7, lower=tuple(lower), upper=tuple(upper),
                      max_velocity=tuple(vmax)))
    rt.tick()
    [ack] = acks(rt)
    assert ack.accepted and "moving inside" in ack.message
    snap = rt.reader.latest()
    assert snap.flags & FLAG_LIMITS_PENDING and snap.held
    # while moving inside, a motion is refused
    rt.send(SwitchMotion(id=rt.next_id(), motion=rt.id(periodic(rt)[0]), period=10.0))
    rt.tick()
    assert [(a.accepted, a.status_code) for a in acks(rt)] == [(False, 409)]
    frames = []
    for _ in range(20000):                                  # at most 20 s of CPG time
        rt.tick()
        frames.append(rt.reader.latest())
        if not frames[-1].flags & FLAG_LIMITS_PENDING:
            break
    assert not frames[-1].flags & FLAG_LIMITS_PENDING, "new limits never took effect"
    events = [m for m in rt.messages() if isinstance(m, RuntimeEvent) and m.kind == "limits"]
    assert len(events) == 1
    assert rt.runtime.limits_id == 7
    assert np.array_equal(rt.runtime.limits.lower, lower)
    # from the switch on, every output is inside the patient's bounds and speed limit
    after = []
    for _ in range(3000):
        rt.tick()
        after.append(rt.reader.latest().frame)
    q = np.array([f.q for f in [frames[-1].frame, *after]])
    dq = np.array([f.dq for f in [frames[-1].frame, *after]])
    assert np.all(q > lower) and np.all(q < upper)
    assert np.all(np.abs(dq) < vmax)
    # and the switch itself was continuous: no jump in position across it
    jumps = np.abs(np.diff(np.array([f.frame.q for f in frames[-5:]] + [after[0].q]), axis=0))
    assert jumps.max() < 1e-3


def test_the_recording_has_one_row_per_10_ms_of_cpg_time_even_after_late_ticks(rt):
    from server.runtime.reader import SharedRecording

    rt.tick(1, 500)
    rt.tick(7, 20)                                          # late wakes: 7 periods at a time
    rt.tick(1, 360)
    recording = SharedRecording(rt.shared, [f"j{i}" for i in range(7)], rt.names, 100.0)
    rows = recording.snapshot()
    t = rows[:, 0]
    # one row per 10 ms cell of CPG time, from t = 0 to 1 s: on the grid, or (after a late
    # tick) at most the 7 periods it covered past its grid point
    cells = np.floor(t / 0.01 + 1e-6)
    assert len(t) == 101 and np.array_equal(cells, np.arange(101))
    assert np.all(t - cells * 0.01 < 0.0071)
    header = recording.header()
    assert header[:4] == ["t", "phase", "motion", "period"] and len(header) == rows.shape[1]
    csv = recording.to_csv().splitlines()
    assert len(csv) == 102 and csv[1].split(",")[2] == rt.names[0]


def test_the_recording_can_be_drained_incrementally_without_losing_rows(rt):
    from server.runtime.reader import SharedRecording

    recording = SharedRecording(rt.shared, [f"j{i}" for i in range(7)], rt.names, 100.0)
    cursor, got = recording.count(), []
    for _ in range(10):
        rt.tick(1, 95)
        rows, cursor, lost = recording.rows_since(cursor)
        assert lost == 0
        got.append(rows)
    t = np.concatenate(got)[:, 0]
    assert len(t) == 95 and np.allclose(np.diff(t), 0.01)
    assert recording.format_rows(got[0][:1]).count(",") == recording.rows_since(0)[0].shape[1] - 1


def test_a_program_of_sets_counts_repetitions_by_phase_rests_and_a_stop_does_not_count(rt):
    """Entries due after a number of cycles of the set before (phase, counted only while the
    program runs and the output is on the cycle: settled) or some seconds after it; motion HOLD_ID is a rest that holds the posture."""
    a, b = (rt.id(n) for n in periodic(rt)[:2])
    rt.tick()
    rt.send(StartProgram(id=rt.next_id(), entries=(
        ProgramEntry(0.0, a, 8.0),
        ProgramEntry(0.0, HOLD_ID, None, after_cycles=2.0),
        ProgramEntry(0.0, b, 9.0, after_s=0.5),
        ProgramEntry(0.0, HOLD_ID, None, after_s=1.0))))
    played = 0.0                      # phase advanced while the program ran set a, s
    last_phase = rt.reader.latest().frame.phase
    held_for = 0
    while True:
        if played > 5.0 and held_for == 0:
            rt.send(Hold(id=rt.next_id()))             # a Stop in the middle of the set
        if held_for == 1500:
            rt.send(Resume(id=rt.next_id()))
        rt.tick()
        snap = rt.reader.latest()
        if snap.held:
            held_for += 1
        step = snap.frame.phase - last_phase
        if snap.program_state == "running" and snap.frame.motion == periodic(rt)[0] \
                and snap.settled and 0 <= step < 4.0:
            # as the report counts: once on the cycle (settled); a jump is no movement
            played += step
        last_phase = snap.frame.phase
        if snap.program_index >= 2:
            break
        assert snap.frame.t < 40.0, "the rest after 2 repetitions never came"
    assert held_for >= 1500
    # the rest came after exactly 2 cycles of 8 s of phase played (one loop period of slack)
    assert played == pytest.approx(16.0, abs=2 * rt.runtime.dt)
    rest_q = snap.frame.q.copy()
    rt.tick(1, 400)
    snap = rt.reader.latest()
    assert snap.frame.motion == "hold" and not snap.held       # a rest, not a Stop
    assert snap.program_index == 2 and np.abs(snap.frame.dq).max() < 0.05
    rt.tick(1, 150)                                            # 0.5 s after the rest: set b
    snap = rt.reader.latest()
    assert snap.frame.motion == periodic(rt)[1] and snap.frame.period == 9.0
    assert np.abs(snap.frame.q - rest_q).max() < 0.05          # it starts from the rest posture
    rt.tick(1, 1010)
    snap = rt.reader.latest()
    # the sets end resting: the station is still (held), so the next Play plays at once
    assert snap.program_state == "finished" and snap.frame.motion == "hold" and snap.held
    assert snap.station == "still"
    steps = [m for m in rt.messages() if isinstance(m, RuntimeEvent) and m.kind == "program_step"]
    assert [s.message.split(" ")[0] for s in steps] == [periodic(rt)[0], "rest", periodic(rt)[1], "rest"]
