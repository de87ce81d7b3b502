"""The station's state machine (server/station.py): the table is complete, and the runtime does
what it says for every (state, command) pair and every runtime event, stepped by hand."""

from __future__ import annotations

import numpy as np
import pytest

from server.config import Settings
from server.runtime.commands import (Ack, CancelProgram, Hold, InitialState, ProgramEntry,
                                     ProgramProgress, Resume, SetGamma, SetLimits, Setpoint,
                                     StartProgram, SwitchMotion)
from server.runtime.shared import HOLD_ID
from server.station import (STATES, TRANSITIONS, WHO, Actor, Event, Refusal, State, Transition,
                            mermaid, next_state, table_rows)
from tests.runtime_support import InProcessRuntime

RUNTIME_STATES = (State.STILL, State.MOVING, State.STOPPED, State.SETTLING)
COMMAND_EVENTS = (Event.PLAY, Event.PROGRAM, Event.STOP, Event.RESUME, Event.LIMITS, Event.TUNE,
                  Event.CANCEL)


def test_every_state_and_event_pair_leads_somewhere_or_is_refused_with_a_reason():
    assert len(TRANSITIONS) == len(State) * len(Event)
    for state, event, outcome in table_rows():
        assert next_state(state, event) is outcome
        if isinstance(outcome, Refusal):
            assert outcome.status in (409, 503) and len(outcome.reason) > 10
        else:
            assert isinstance(outcome, Transition) and outcome.to
            assert len(outcome.to) == 1 or outcome.when      # several targets say which when
    assert set(WHO) == set(Event)
    assert STATES[0] == State.STILL


def test_a_stop_is_never_refused_while_the_arm_can_move_and_nothing_leaves_a_fault_but_recovery():
    for state in State:
        outcome = next_state(state, Event.STOP)
        if state != State.FAULT:               # in a fault the runtime is down: nothing moves
            assert isinstance(outcome, Transition)
            assert set(outcome.to) <= {State.STILL, State.STOPPED}
    assert WHO[Event.STOP] == Actor.ANYONE
    leaving = [e for e in Event if isinstance(next_state(State.FAULT, e), Transition)
               and next_state(State.FAULT, e).target != State.FAULT]
    assert leaving == [Event.RECOVERED]
    # only a runtime event ever makes the arm `still` from moving by itself
    for event in Event:
        outcome = next_state(State.STILL, event)
        if isinstance(outcome, Transition) and State.MOVING in outcome.to:
            assert WHO[event] == Actor.OPERATOR


def test_the_diagram_draws_every_allowed_transition():
    text = mermaid()
    assert text.startswith("stateDiagram-v2")
    assert "[*] --> still" in text
    assert "moving --> stopped: stop (anyone)" in text
    assert "settling --> still: settled (runtime)" in text
    assert "fault --> still: recovered (runtime)" in text


# ------------------------------------------------------------------------------ the runtime
SETTINGS = dict(console=False, simulate=False, history_path=":memory:")


def periodic(rt: InProcessRuntime) -> list[int]:
    return [rt.id(n) for n in rt.names if "circle" in n]


def far_limits(rt: InProcessRuntime) -> SetLimits:
    """Bounds whose range of joint 1 is 0.5 rad away from where the arm is: settling takes
    seconds."""
    lim = rt.runtime.robot.limits
    lower, upper = lim.lower.copy(), lim.upper.copy()
    q = rt.reader.latest().frame.q
    lower[0], upper[0] = q[0] + 0.5, q[0] + 0.9
    return SetLimits(id=rt.next_id(), limits_id=7, lower=tuple(lower), upper=tuple(upper),
                     max_velocity=tuple(lim.max_velocity))


def in_state(state: State) -> InProcessRuntime:
    """A runtime in `state`, with what each command's guard needs: a program (a motion, then a
    rest) running or paused, something to resume."""
    a, b = periodic_ids()
    program = (ProgramEntry(0.0, a, 10.0), ProgramEntry(0.0, HOLD_ID, None, after_s=30.0))
    if state == State.STILL:          # a restart: still, with a paused program to continue
        initial = InitialState(position=None, velocity=None,
                               setpoint=Setpoint(HOLD_ID, None, 10.0, held=True),
                               resume=Setpoint(a, 10.0, 10.0), recovered=True,
                               program=ProgramProgress(program, 1, 1.0, 0.0, 0.1))
        rt = InProcessRuntime(Settings(**SETTINGS), initial=initial)
        rt.tick(1, 5)
    else:
        rt = InProcessRuntime(Settings(**SETTINGS), motion="horizontal_circle")
        rt.send(StartProgram(id=rt.next_id(), entries=program))
        rt.tick(1, 50)
        if state == State.STOPPED:
            rt.send(Hold(id=rt.next_id()))
            rt.tick(50, 60)                     # 3 s: the stop has brought the arm to rest
        elif state == State.SETTLING:
            rt.send(far_limits(rt))
            rt.tick(1, 5)
    rt.messages()
    assert rt.reader.latest().station == state
    return rt


_IDS: list[int] = []


def periodic_ids() -> tuple[int, int]:
    if not _IDS:
        from motions.library import load_library

        library = load_library("iiwa")
        _IDS.extend(i for i, n in enumerate(library.names) if "circle" in n)
    return _IDS[0], _IDS[1]


def command_for(event: Event, rt: InProcessRuntime):
    a, b = periodic_ids()
    i = rt.next_id()
    return {
        Event.PLAY: SwitchMotion(id=i, motion=b, period=9.0),
        Event.PROGRAM: StartProgram(id=i, entries=(ProgramEntry(0.0, b, 9.0),)),
        Event.STOP: Hold(id=i),
        Event.RESUME: Resume(id=i),
        Event.LIMITS: far_limits(rt),
        Event.TUNE: SetGamma(id=i, gamma=5.0),
        Event.CANCEL: CancelProgram(id=i, reason="test"),
    }[event]


@pytest.mark.parametrize("event", COMMAND_EVENTS, ids=lambda e: e.value)
@pytest.mark.parametrize("state", RUNTIME_STATES, ids=lambda s: s.value)
def test_the_runtime_applies_the_table_for_every_state_and_command(state, event):
    rt = in_state(state)
    try:
        expected = next_state(state, event)
        q_before = rt.reader.latest().frame.q.copy()
        rt.send(command_for(event, rt))
        rt.tick()
        [ack] = [m for m in rt.messages() if isinstance(m, Ack)]
        snap = rt.reader.latest()
        if isinstance(expected, Refusal):
            assert not ack.accepted and ack.status_code == expected.status
            assert ack.message == expected.reason
            assert snap.station == state                      # nothing changed
        else:
            assert ack.accepted, ack.message
            assert snap.station in expected.to, (snap.station, expected)
        rt.tick(1, 200)
        snap = rt.reader.latest()
        moved = np.abs(snap.frame.q - q_before).max()
        if snap.station in (State.STILL, State.STOPPED) and state in (State.STILL, State.STOPPED):
            assert moved < 1e-3, f"{state.value} + {event.value}: the arm moved {moved:.2g} rad"
    finally:
        rt.close()


def test_settled_finished_and_fault_are_the_runtimes_own_transitions():
    rt = in_state(State.SETTLING)
    try:
        for _ in range(400):                    # settled: at most 20 s of loop time
            rt.tick(50)
            if rt.reader.latest().station != State.SETTLING:
                break
        snap = rt.reader.latest()
        assert snap.station == State.STILL and snap.limits_id == 7 and not snap.limits_pending
    finally:
        rt.close()
    rt = InProcessRuntime(Settings(**SETTINGS), motion="horizontal_circle")
    try:                                        # finished, resting: still
        a, _ = periodic_ids()
        rt.send(StartProgram(id=rt.next_id(), entries=(
            ProgramEntry(0.0, a, 10.0), ProgramEntry(0.2, HOLD_ID, None))))
        rt.tick(1, 300)
        snap = rt.reader.latest()
        assert snap.program_state == "finished" and snap.station == State.STILL and snap.held
        rt.send(SwitchMotion(id=rt.next_id(), motion=a, period=10.0))
        rt.tick()                               # still: the next Play plays at once
        assert rt.reader.latest().station == State.MOVING
        osc = rt.runtime.osc                    # fault (then recovered): still, holding
        osc.step = lambda: (_ for _ in ()).throw(RuntimeError("injected"))
        rt.tick(1, 3)
        del osc.step
        rt.tick(1, 3)
        snap = rt.reader.latest()
        assert snap.station == State.STILL and snap.held and snap.resume_motion is None
    finally:
        rt.close()


def test_the_stop_channel_wins_over_queued_commands_and_a_stop_while_settling_waits_for_resume():
    rt = in_state(State.SETTLING)
    try:
        header = rt.shared.header
        from server.runtime.shared import Header

        rt.send(SwitchMotion(id=rt.next_id(), motion=periodic_ids()[0], period=9.0))
        header[Header.STOP_REQUEST] += 1        # what RuntimeSupervisor.stop_now writes
        rt.tick()
        assert header[Header.STOP_APPLIED] == header[Header.STOP_REQUEST]
        assert header[Header.STOP_SEQ] == rt.reader.latest().frame.seq
        snap = rt.reader.latest()
        assert snap.station == State.STOPPED and snap.limits_pending
        q = snap.frame.q.copy()
        rt.tick(50, 40)                         # 2 s stopped: the new limits wait, it holds
        snap = rt.reader.latest()
        assert snap.station == State.STOPPED and snap.limits_pending
        assert np.abs(snap.frame.q - q).max() < 0.02
        rt.send(Resume(id=rt.next_id()))
        rt.tick()
        assert rt.reader.latest().station == State.SETTLING
    finally:
        rt.close()


def test_limits_far_from_the_arm_at_the_slowest_accepted_speed_settle_in_bounded_time():
    """An accepted limits change always completes: a range 1 rad away from the arm, every joint
    at the slowest speed limit accepted (MIN_SPEED_LIMIT), settles within 30 s of loop time."""
    from server.validation import MIN_RANGE, MIN_SPEED_LIMIT

    rt = InProcessRuntime(Settings(**SETTINGS), motion="horizontal_circle")
    try:
        rt.tick(1, 100)
        lim = rt.runtime.robot.limits
        q = rt.reader.latest().frame.q
        lower, upper = lim.lower.copy(), lim.upper.copy()
        lower[0], upper[0] = q[0] + 1.0, q[0] + 1.0 + MIN_RANGE
        rt.send(SetLimits(id=rt.next_id(), limits_id=3, lower=tuple(lower), upper=tuple(upper),
                          max_velocity=(MIN_SPEED_LIMIT,) * lim.n))
        for _ in range(600):
            rt.tick(50)
            if not rt.reader.latest().limits_pending:
                break
        snap = rt.reader.latest()
        assert not snap.limits_pending and snap.limits_id == 3, snap.frame.t
        assert snap.frame.t < 30.0 and snap.station == State.STILL
        assert rt.runtime.shared.header[16] == 0            # no fault
        assert lower[0] < snap.frame.q[0] < upper[0]
    finally:
        rt.close()


def test_docs_safety_draws_the_table_of_the_code():
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, str(repo / "scripts" / "safety_doc.py"), "--check"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_a_command_sent_before_a_stop_cannot_start_the_arm_after_it():
    """A program (or a Resume, a Play from still, new limits) validated before a stop but
    reaching the loop after it is refused: the stop wins. Harmless ones still apply."""
    from server.runtime.shared import Header

    rt = in_state(State.MOVING)
    try:
        a, b = periodic_ids()
        header = rt.shared.header
        epoch = int(header[Header.STOP_REQUEST])
        rt.send(StartProgram(id=rt.next_id(), entries=(ProgramEntry(0.0, b, 9.0),),
                             stop_epoch=epoch))
        rt.send(SwitchMotion(id=rt.next_id(), motion=b, period=9.5, stop_epoch=epoch))
        header[Header.STOP_REQUEST] += 1        # the stop comes in while they wait
        rt.tick()
        program, play = [m for m in rt.messages() if isinstance(m, Ack)]
        assert not program.accepted and program.status_code == 409
        assert "the stop wins" in program.message
        assert play.accepted and "resume will play" in play.message   # stopped: nothing moves
        snap = rt.reader.latest()
        assert snap.station == State.STOPPED and snap.resume_period == 9.5
        rt.send(Resume(id=rt.next_id(), stop_epoch=int(header[Header.STOP_REQUEST])))
        rt.tick()                               # sent after the stop: it applies
        assert rt.reader.latest().station == State.MOVING
    finally:
        rt.close()
