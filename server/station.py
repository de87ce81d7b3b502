"""The station's safety model: one state machine, as a typed table, that every path goes through.

The arm is in exactly one of five states:

- `still`: power-up, after any restart and after any fault. The arm holds the posture it has;
  nothing moves until an operator plays something.
- `moving`: a motion or a program plays (a program's rests included).
- `stopped`: someone stopped it. It holds where the stop caught it; Resume continues what was
  playing (a paused program included).
- `settling`: new bounds (a patient's range) were accepted; the arm moves into them and holds
  there, then the bounds take effect and the station is `still`.
- `fault`: the runtime process is down (dead, or restarting). Its restart comes up `still`.

`TRANSITIONS` maps every (state, event) pair to either a `Transition` (the states it may lead
to and who may cause it) or a `Refusal` (the HTTP status and the reason a client is told).
The runtime process applies the table at every command (`server.runtime.apply`), so the
state it publishes in each frame is the state of record; the API process checks the same table
before it writes anything (`Controller`), so a refused request names the reason at once.
`tests/test_station.py` checks that every pair is in the table, and drives the runtime through
every transition; `docs/safety.md` draws the diagram from this table (`mermaid()`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = ["Actor", "Event", "Refusal", "State", "STATES", "TRANSITIONS", "Transition",
           "mermaid", "next_state", "table_rows"]


class State(str, Enum):
    """What the arm is doing (the value is what clients read)."""

    STILL = "still"
    MOVING = "moving"
    STOPPED = "stopped"
    SETTLING = "settling"
    FAULT = "fault"


#: the states in the order of their code in a frame (`server.runtime.shared`'s STATION field)
STATES: tuple[State, ...] = tuple(State)


class Event(str, Enum):
    """What may change the state."""

    PLAY = "play"            # play a motion, or change its period (POST /api/command)
    PROGRAM = "program"      # start a program or a session's sets
    STOP = "stop"            # hold the posture: REST hold, the console's STOP, the robot client
    RESUME = "resume"        # continue what a stop interrupted
    LIMITS = "limits"        # new bounds: a patient's range of motion, or the robot's again
    TUNE = "tune"            # change the phase gain, add a motion: nothing starts moving
    CANCEL = "cancel"        # cancel the running program; the motion it reached keeps playing
    SETTLED = "settled"      # the runtime: the arm is inside the new bounds, they are in effect
    FINISHED = "finished"    # the runtime: a program reached its end
    FAULT = "fault"          # the runtime faulted (it holds the last valid output) or died
    RECOVERED = "recovered"  # the runtime holds again: the hold after a fault, or a restart


class Actor(str, Enum):
    """Who may cause an event."""

    OPERATOR = "operator"    # a client allowed to change the robot (the token; the console's
                             # tab in control)
    ANYONE = "anyone"        # whoever may reach the service's stop: a stop is never blocked
    RUNTIME = "runtime"      # the runtime process or its supervisor, by themselves


#: who may cause each event
WHO: dict[Event, Actor] = {
    Event.PLAY: Actor.OPERATOR, Event.PROGRAM: Actor.OPERATOR, Event.STOP: Actor.ANYONE,
    Event.RESUME: Actor.OPERATOR, Event.LIMITS: Actor.OPERATOR, Event.TUNE: Actor.OPERATOR,
    Event.CANCEL: Actor.OPERATOR, Event.SETTLED: Actor.RUNTIME, Event.FINISHED: Actor.RUNTIME,
    Event.FAULT: Actor.RUNTIME, Event.RECOVERED: Actor.RUNTIME,
}


@dataclass(frozen=True)
class Transition:
    """An allowed event: it leads to `to[0]`, or to another of `to` when `when` says so."""

    to: tuple[State, ...]
    note: str = ""
    when: str = ""            # which of `to` applies, when there are several

    @property
    def target(self) -> State:
        return self.to[0]


@dataclass(frozen=True)
class Refusal:
    """A forbidden event: the request is refused with `status` and `reason`, nothing changes."""

    status: int
    reason: str


def _go(*to: State, note: str = "", when: str = "") -> Transition:
    return Transition(to=tuple(to), note=note, when=when)


S, E = State, Event
_DOWN = Refusal(503, "the runtime process is down; a new one is starting and comes up still: "
                     "try again in a few seconds")
_SETTLING = Refusal(409, "the arm is moving inside the new limits; they take effect once it is "
                         "there (a few seconds)")
_NOT_STOPPED = Refusal(409, "not stopped: nothing to resume")
_NO_LIMITS = Refusal(409, "no new limits are pending")
_NO_PROGRAM = Refusal(409, "no program is running")
_NOT_DOWN = Refusal(409, "the runtime is not down: nothing to recover from")

#: every (state, event) pair: where it leads, or why it is refused
TRANSITIONS: dict[tuple[State, Event], Transition | Refusal] = {
    # -- still: holds its posture until an operator plays something
    (S.STILL, E.PLAY): _go(S.MOVING),
    (S.STILL, E.PROGRAM): _go(S.MOVING),
    (S.STILL, E.STOP): _go(S.STILL, note="already still"),
    (S.STILL, E.RESUME): _go(S.MOVING, note="after a restart: continues what the stop or the "
                                           "crash interrupted (409 when there is nothing)"),
    (S.STILL, E.LIMITS): _go(S.SETTLING),
    (S.STILL, E.TUNE): _go(S.STILL),
    (S.STILL, E.CANCEL): _go(S.STILL, note="a program paused by a restart is dropped (409 "
                                          "when there is none)"),
    (S.STILL, E.SETTLED): _NO_LIMITS,
    (S.STILL, E.FINISHED): _NO_PROGRAM,
    (S.STILL, E.FAULT): _go(S.FAULT),
    (S.STILL, E.RECOVERED): _NOT_DOWN,
    # -- moving
    (S.MOVING, E.PLAY): _go(S.MOVING),
    (S.MOVING, E.PROGRAM): _go(S.MOVING, note="replaces the running program"),
    (S.MOVING, E.STOP): _go(S.STOPPED, note="holds the posture; pauses a program"),
    (S.MOVING, E.RESUME): _NOT_STOPPED,
    (S.MOVING, E.LIMITS): _go(S.SETTLING, note="cancels a program"),
    (S.MOVING, E.TUNE): _go(S.MOVING),
    (S.MOVING, E.CANCEL): _go(S.MOVING, S.STILL, when="still when the program was resting"),
    (S.MOVING, E.SETTLED): _NO_LIMITS,
    (S.MOVING, E.FINISHED): _go(S.MOVING, S.STILL, when="still when the program ends resting "
                                                        "(a session's sets do)"),
    (S.MOVING, E.FAULT): _go(S.FAULT),
    (S.MOVING, E.RECOVERED): _NOT_DOWN,
    # -- stopped: holds where the stop caught it
    (S.STOPPED, E.PLAY): _go(S.STOPPED, note="changes what Resume plays; nothing moves"),
    (S.STOPPED, E.PROGRAM): _go(S.MOVING),
    (S.STOPPED, E.STOP): _go(S.STOPPED, note="already stopped"),
    (S.STOPPED, E.RESUME): _go(S.MOVING, S.SETTLING, when="settling when the stop caught the "
                                                         "arm moving into new limits"),
    (S.STOPPED, E.LIMITS): _go(S.SETTLING),
    (S.STOPPED, E.TUNE): _go(S.STOPPED),
    (S.STOPPED, E.CANCEL): _go(S.STOPPED),
    (S.STOPPED, E.SETTLED): _NO_LIMITS,
    (S.STOPPED, E.FINISHED): _NO_PROGRAM,
    (S.STOPPED, E.FAULT): _go(S.FAULT),
    (S.STOPPED, E.RECOVERED): _NOT_DOWN,
    # -- settling: moving into new bounds
    (S.SETTLING, E.PLAY): _SETTLING,
    (S.SETTLING, E.PROGRAM): _SETTLING,
    (S.SETTLING, E.STOP): _go(S.STOPPED, note="holds where it is; Resume settles on"),
    (S.SETTLING, E.RESUME): _NOT_STOPPED,
    (S.SETTLING, E.LIMITS): _go(S.SETTLING, note="the newest bounds replace the pending ones"),
    (S.SETTLING, E.TUNE): _go(S.SETTLING),
    (S.SETTLING, E.CANCEL): _NO_PROGRAM,
    (S.SETTLING, E.SETTLED): _go(S.STILL),
    (S.SETTLING, E.FINISHED): _NO_PROGRAM,
    (S.SETTLING, E.FAULT): _go(S.FAULT),
    (S.SETTLING, E.RECOVERED): _NOT_DOWN,
    # -- fault: the runtime is down
    (S.FAULT, E.PLAY): _DOWN,
    (S.FAULT, E.PROGRAM): _DOWN,
    (S.FAULT, E.STOP): Refusal(503, "the runtime process is down, so nothing moves; its "
                                    "restart comes up still"),
    (S.FAULT, E.RESUME): _DOWN,
    (S.FAULT, E.LIMITS): _DOWN,
    (S.FAULT, E.TUNE): _DOWN,
    (S.FAULT, E.CANCEL): _DOWN,
    (S.FAULT, E.SETTLED): _NO_LIMITS,
    (S.FAULT, E.FINISHED): _NO_PROGRAM,
    (S.FAULT, E.FAULT): _go(S.FAULT),
    (S.FAULT, E.RECOVERED): _go(S.STILL, note="a new runtime, or the hold after a loop fault"),
}


def next_state(state: State, event: Event) -> Transition | Refusal:
    """What `event` does in `state` (every pair is in the table)."""
    return TRANSITIONS[(state, event)]


def table_rows() -> list[tuple[State, Event, Transition | Refusal]]:
    """The table in state order, then event order (for docs and tests)."""
    return [(s, e, TRANSITIONS[(s, e)]) for s in State for e in Event]


def mermaid() -> str:
    """The allowed transitions as a mermaid state diagram (refusals are left out)."""
    lines = ["stateDiagram-v2", "    [*] --> still: power-up, restart"]
    for state, event, outcome in table_rows():
        if not isinstance(outcome, Transition):
            continue
        for target in outcome.to:
            if target == state and event in (E.STOP, E.TUNE, E.FAULT):
                continue            # self-loops that change nothing: left out of the picture
            lines.append(f"    {state.value} --> {target.value}: {event.value} "
                         f"({WHO[event].value})")
    return "\n".join(lines) + "\n"
