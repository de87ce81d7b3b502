"""The console's goal of a session without a browser: the "Goal of this session" field read as
the service keeps it (one line, no control characters, empty for none, too long refused naming
the field), the running session's line with the goal (markdown-escaped), and a real controller
and therapy service: the goal goes with the start, the hub's view carries it to the line, the
service refuses a goal too long with a 422 naming it (recorded) and starts nothing."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

import cpg
from server.therapy.goal import MAX_GOAL_CHARS, clean_goal
from web import words
from web.therapy_form import FormError, goal_from_form
from web.therapy_session import running_text


@pytest.mark.parametrize("typed, kept", [
    ("reach 5 cm further forward than last week", "reach 5 cm further forward than last week"),
    ("  two\tlines\r\nin one \u2028 ", "two lines in one"),
    ("bell\x07 and nul\x00 and del\x7f and c1\x85", "bell and nul and del and c1"),
    ("", None), ("   \n\t ", None),
    ("lone \ud800 surrogate", "lone \ufffd surrogate"),
    ("Ärztin ✓ → 5 cm", "Ärztin ✓ → 5 cm"),
])
def test_the_goal_as_typed_is_the_goal_the_service_keeps(typed: str, kept: str | None) -> None:
    assert goal_from_form(typed) == kept == clean_goal(typed)
    assert clean_goal(kept) == kept                      # cleaning twice changes nothing


def test_a_goal_too_long_is_refused_naming_the_field() -> None:
    assert goal_from_form("x" * MAX_GOAL_CHARS) == "x" * MAX_GOAL_CHARS
    assert goal_from_form("x  \t " * 150) == " ".join(["x"] * 150)   # 750 typed, 299 kept
    with pytest.raises(FormError) as err:
        goal_from_form("xy" * MAX_GOAL_CHARS)
    assert err.value.field == words.GOAL_LABEL
    assert err.value.message == (f"{words.GOAL_LABEL}: at most {MAX_GOAL_CHARS} characters; this "
                                 f"one has {2 * MAX_GOAL_CHARS}: say it shorter")


def test_a_goal_of_spaces_squeezed_still_past_the_limit_is_refused() -> None:
    with pytest.raises(FormError):
        goal_from_form("x " * MAX_GOAL_CHARS)   # "x x ... x": 599 characters once squeezed


def test_the_running_sessions_line_shows_the_goal_as_text() -> None:
    line = running_text(7, "P\\-014", 125.4, "reach *5 cm* <further> [x](y)",
                        "Set 2 of 3 · repetition 4 of 5")
    assert line.split("  \n") == [
        "**Session 7 running** for patient **P\\-014**: 2:05 (min:s) so far.",
        "Goal: *reach \\*5 cm\\* \\<further\\> \\[x\\](y)*",
        "**Set 2 of 3 · repetition 4 of 5**"]
    assert running_text(7, "P", 3.0) == "**Session 7 running** for patient **P**: 0:03 (min:s) so far."
    assert "Goal" not in running_text(7, "P", 3.0, None, "rest 8 s")


# ---------------------------------------------------------------- a real controller and service
@pytest.fixture()
def service(tmp_path: Path) -> Iterator[object]:
    from server.config import Settings
    from server.controller import Controller
    from server.therapy.service import TherapyService

    ctl = Controller(Settings(history_path=tmp_path / "history.sqlite3", console=False,
                              simulate=False))
    ctl.start()
    svc = TherapyService(ctl)
    try:
        svc.start()
        yield svc
    finally:
        svc.stop()
        ctl.stop()


def test_the_goal_goes_with_the_start_and_reaches_the_running_line(service) -> None:
    from server.validation import CommandError
    from web.control_lock import ControlLock
    from web.therapy_hub import TherapyContext, TherapyHub

    ctl = service.controller
    lim = ctl.robot_limits
    patient = service.create_patient("P-goal", "", cpg.JointLimits(
        lim.lower + 0.1, lim.upper - 0.1, lim.max_velocity), client="test")["id"]
    with pytest.raises(CommandError) as err:
        service.start_session(patient, goal="x" * (MAX_GOAL_CHARS + 1), client="console test")
    assert err.value.status_code == 422 and err.value.message.startswith("goal: at most")
    assert service.list_sessions() == []
    refused = ctl.history.page(kind="session", accepted=False, limit=5)["items"]
    assert refused and refused[0]["message"].startswith("goal: ")
    # what the console's Start sends: the field as the form reads it
    started = service.start_session(patient, goal=goal_from_form("  lift\tthe cup  "),
                                    client="console test")
    assert started["goal"] == "lift the cup"
    hub = TherapyHub(TherapyContext(service=service, controller=ctl, lock=ControlLock(),
                                    command_error=(CommandError,),
                                    joint_labels=[f"joint {j + 1}" for j in range(7)],
                                    robot_limits=lim, on_command=lambda: None))
    session = hub.read().session
    assert session is not None and session["goal"] == "lift the cup"
    line = running_text(int(session["id"]), "P-goal", 1.0, session.get("goal"))
    assert "  \nGoal: *lift the cup*" in line
    changed = service.set_session_goal(started["id"], "lift the cup twice", client="console test")
    assert changed["goal"] == "lift the cup twice" == hub.read().session["goal"]
    ended = service.end_session(started["id"], client="console test")
    assert ended["goal"] == "lift the cup twice"
