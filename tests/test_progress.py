"""A program of sets' progress in a therapist's words (`server.controller.progress`), from the
entries the compiler makes and what the runtime publishes."""

from __future__ import annotations

from server.controller.progress import Published, sets_progress
from server.records import ProgramEntryResolved as E

#: 3 sets of 5 repetitions at 6 s with 10 s rests, as `server.controller.program.sets` makes them
SETS = [E(t=0, motion="circle", period=6.0, set_index=0),
        E(t=30, motion="rest", period=None, after_cycles=5.0),
        E(t=40, motion="circle", period=6.0, after_s=10.0, set_index=1),
        E(t=70, motion="rest", period=None, after_cycles=5.0),
        E(t=80, motion="line", period=4.0, after_s=10.0, set_index=2),
        E(t=100, motion="rest", period=None, after_cycles=5.0)]


def now(next_index: int, *, cycles: float = 0.0, elapsed: float = 0.0, mark: float = 0.0,
        settled: bool = True, station: str = "moving", state: str = "running") -> Published:
    return Published(state=state, next_index=next_index, elapsed=elapsed, mark=mark,
                     cycles=cycles, settled=settled, station=station)


def test_a_set_in_sets_and_repetitions():
    p = sets_progress(SETS, now(3, cycles=3.2))
    assert (p.phase, p.set, p.sets, p.repetition, p.repetitions) == ("set", 2, 3, 4, 5)
    assert p.text == "Set 2 of 3 · repetition 4 of 5"
    # the last repetition stays "5 of 5" until the rest comes, never "6 of 5"
    assert sets_progress(SETS, now(3, cycles=5.0)).repetition == 5


def test_settling_stopped_and_rest():
    assert sets_progress(SETS, now(1, settled=False)).text == \
        "Set 1 of 3 · repetition 1 of 5 · settling onto the path"
    stopped = sets_progress(SETS, now(3, cycles=1.5, station="stopped", state="paused"))
    assert stopped.phase == "stopped"
    assert stopped.text == "Set 2 of 3 · repetition 2 of 5 · stopped: press Resume"
    rest = sets_progress(SETS, now(4, elapsed=73.0, mark=71.0))
    assert (rest.phase, rest.rest_left_s) == ("rest", 8.0)
    assert rest.text == "rest 8 s · then set 3 of 3"


def test_the_end_and_a_timeline():
    assert sets_progress(SETS, now(6, state="finished")).text == "3 sets: all sets done"
    assert sets_progress(SETS, now(3, state="cancelled")).phase == "ended"
    timeline = [E(t=0, motion="circle", period=6.0), E(t=10, motion="line", period=4.0)]
    assert sets_progress(timeline, now(1)) is None


def test_a_set_of_minutes():
    minutes = [E(t=0, motion="circle", period=6.0, set_index=0),
               E(t=120, motion="rest", period=None, after_s=120.0)]
    assert sets_progress(minutes, now(1, elapsed=65.0, mark=0.0)).text == "Set 1 of 1 · 1:05 of 2:00"


def test_the_console_shows_it_beside_stop():
    """The console's program view and the status's first line (which the page shows beside its
    floating STOP) carry the same words."""
    from web.panels import headline
    from web.state_view import StateView, program_view

    status = {"state": "paused", "entries": [e.model_dump() for e in SETS], "next_index": 3,
              "elapsed": 50.0, "progress": sets_progress(SETS, now(
                  3, cycles=3.2, station="stopped", state="paused")).model_dump()}
    view = program_view(status)
    assert view["sets"] and view["active"]
    assert view["fraction"] == (1 + 3 / 5) / 3            # set 2 of 3, 3 of its 5 done
    state = {"held": True, "motion": "hold", "period": None, "gamma": 10.0, "station": "stopped",
             "resume_motion": "circle", "resume_period": 6.0}
    line = headline(StateView.from_state(state, status))
    assert line == "&#x25A0; STOPPED · Set 2 of 3 · repetition 4 of 5 · press Resume to continue"
