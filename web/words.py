"""What the console says, in a therapist's words, with the engineer's term as a hint.

Labels are constants (the browser tests find the inputs by them); the functions turn the
service's values into short lines. Periods are in s, hand speeds in cm/s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

# the history's words are the service's (the report uses them too); the console shows the same
from server.event_words import FOLLOW_SHAPE, FOLLOW_TIMING, display_name, mode_text  # noqa: F401

#: Input labels.
MOTION_LABEL = "Exercise"
MOTION_HINT = "The motion from the library that the arm plays."
PERIOD_LABEL = "Period (s)"
PERIOD_HINT = ("Time for one lap of the path, in seconds (the period T). Type a value and press "
               "Enter or Apply; values outside the allowed range are refused, never changed.")
APPLY_PERIOD_LABEL = "Apply"
PERIOD_SLIDER_LABEL = "Period slider (s)"
PERIOD_SLIDER_HINT = "Drag and let go: the period is sent once, when you release the slider."
APPLY_SLIDER_LABEL = "Apply the slider"  # hidden; console.js clicks it when a drag ends
MODE_LABEL = "Follow"
MODE_HINT = ("follow the shape: after a push the arm rejoins the path where it is (AOS, orbital "
             "stability). follow the timing: it catches up with the clock (AS, tracking).")
STOP_LABEL = "STOP"  # hidden; the floating Stop of console.js clicks it
STOP_HINT = "Smoothly stop and hold the posture (hold). Key: Escape or Space."
RESUME_LABEL = "Resume"
RESUME_HINT = "Continue the motion (and a paused program) from where it stopped."
ASK_CONTROL_LABEL = "Ask for control"
ASK_CONTROL_HINT = ("Only one tab steers the arm at a time; the others watch. The tab in control "
                    "is asked and answers; with nobody in control you get it at once.")
TAKE_CONTROL_LABEL = ASK_CONTROL_LABEL  # the older name (tests/test_console_therapy_browser.py)
FORCE_CONTROL_LABEL = "Take control without asking"
FORCE_CONTROL_HINT = ("A supervisor's override, for when the person in control cannot answer. "
                      "It asks you to confirm, and is recorded with both names.")
ACCEPT_CONTROL_LABEL = "Accept"
DECLINE_CONTROL_LABEL = "Decline"
FORCE_CONFIRM_LABEL = "Yes, take control"
FORCE_KEEP_LABEL = "No, keep watching"
START_PROGRAM_LABEL = "Start the rehabilitation program"
END_PROGRAM_LABEL = "End the program"
CONFIRM_LABEL = "Yes, end the program"
KEEP_LABEL = "No, keep the program"


def joint_labels(names: Sequence[str]) -> list[str]:
    """Short joint names from the URDF's: words split on `_`, the leading words every name
    shares dropped while each name keeps at least two words.

    `lbr_iiwa_joint_1..7` -> `joint 1..7`; `panda_joint1..7` stays `panda joint1..7`.
    """
    words = [display_name(n).split() for n in names]
    drop = 0
    while words and all(len(w) > drop + 2 for w in words) and \
            len({w[drop] for w in words}) == 1:
        drop += 1
    labels = [" ".join(w[drop:]) for w in words]
    return labels if len(set(labels)) == len(labels) else [display_name(n) for n in names]


def path_length_m(points: np.ndarray) -> float:
    """Length of a closed path (N, 3) m, in m."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] < 2:
        return 0.0
    return float(np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1).sum())


def hand_speed_cm_s(path_m: float, period_s: float | None) -> float | None:
    """Mean speed of the hand, cm/s, along a closed path of `path_m` m in `period_s` s."""
    if not period_s or period_s <= 0 or path_m <= 0:
        return None
    return 100.0 * path_m / period_s


def period_text(period: float | None, path_m: float) -> str:
    """`10.0 s (hand about 9 cm/s)`, or `no period (a posture)`."""
    if period is None:
        return "no period (a posture)"
    speed = hand_speed_cm_s(path_m, period)
    return f"{period:.1f} s" + ("" if speed is None else f" (hand about {speed:.0f} cm/s)")


def fastest_safe_text(t_min: float, path_m: float) -> str:
    """The shortest period the joint speed limits allow, in words, T_min as the hint line."""
    speed = hand_speed_cm_s(path_m, t_min)
    hand = "" if speed is None else f", hand about {speed:.0f} cm/s"
    return (f"Fastest safe period: **{math.ceil(t_min * 10) / 10:.1f} s**{hand}<br/>"
            f"<small>T<sub>min</sub> = {t_min:.2f} s: faster, a joint would pass its speed "
            "limit</small>")


def settled_text(converged: bool | None) -> str:
    if converged is None:
        return "settling: unknown"
    return "settled on the path" if converged else "settling onto the path"


def clock(ts: float) -> str:
    """Local wall-clock time of a unix time, HH:MM:SS."""
    return time.strftime("%H:%M:%S", time.localtime(ts))


def who(client: str) -> str:
    """A history `client` string in short words: `console ann from 10.0.0.2:5111` ->
    `ann (console, 10.0.0.2)`; `http 127.0.0.1:4242 (bed 3)` -> `bed 3 (REST, 127.0.0.1)`."""
    text = str(client or "?")
    if text.startswith("console "):
        rest = text[len("console "):]
        name, _, where = rest.rpartition("from ")
        name = name.strip() or "someone"
        host = where.rsplit(":", 1)[0] if where else "?"
        return f"{name} (console, {host})"
    if text.startswith("http "):
        rest = text[len("http "):]
        where, _, name = rest.partition(" (")
        host = where.rsplit(":", 1)[0]
        name = name.rstrip(")")
        return f"{name} (REST, {host})" if name else f"REST client {host}"
    if text.startswith("program"):
        return "the program"
    return text


# ------------------------------------------------------------------ control of the console
# `holder`, `asker`: a tab's name (status lines) or `who(tab.client)` (prompts and the feed).
def needs_control_text(holder: str | None) -> str:
    """Why a watching tab's change is refused (the console's own 409)."""
    return (f"{holder} has control: press {ASK_CONTROL_LABEL} first" if holder
            else f"nobody has control: press {ASK_CONTROL_LABEL} first")


def control_status(holds: bool, holder: str | None, waiting_for: str | None = None,
                   other_asker: str | None = None) -> str:
    """The line at the top of a tab's Control folder (markdown; names escaped here)."""
    if holds:
        asking = (f" **{escape_markdown(other_asker)}** is asking for it." if other_asker
                  else " The other tabs watch.")
        return "**You have control.**" + asking
    if waiting_for is not None:
        return (f"Waiting for **{escape_markdown(waiting_for)}** to answer your request "
                "for control.")
    if holder is None:
        return "Nobody has control; you are watching."
    asking = f" {escape_markdown(other_asker)} is asking for it." if other_asker else ""
    return f"**{escape_markdown(holder)}** has control; you are watching.{asking}"


def request_title(asker: str) -> str:
    return f"{asker} asks for control"


def request_text(asker: str) -> str:
    """The holder's prompt (markdown)."""
    name = escape_markdown(asker)
    return (f"**{name}** asks for control of the arm.<br/>*{ACCEPT_CONTROL_LABEL}*: they steer "
            f"and you watch. *{DECLINE_CONTROL_LABEL}*: you keep control. Stop works from every "
            "tab either way.")


def force_title(holder: str) -> str:
    return f"Take control from {holder} without asking?"


def force_text(holder: str) -> str:
    """The confirmation of a supervisor's override (markdown)."""
    return (f"**{escape_markdown(holder)}** is not asked. Use this only when they cannot answer. "
            "The feed and the service's history record it with both names.")


def waiting_text(holder: str) -> str:
    return f"Your request is sent; waiting for {holder} to answer."


def busy_text(asker: str, holder: str) -> str:
    return (f"{asker} is already asking {holder} for control; ask again once they have an "
            "answer.")


def declined_text(holder: str) -> str:
    return f"{holder} declined your request for control; they keep it."


def withdrawn_text(asker: str) -> str:
    return f"{asker} closed their tab; their request for control ended."


def force_moot_text() -> str:
    return "Control moved to someone else meanwhile; nothing was taken. Ask them instead."


def granted_text(how: str, previous: str | None) -> str:
    """Told to the tab that now has control (how: a `web.control_lock.How` value). Worded
    unlike the status line, which says "You have control." on its own."""
    return {"accepted": f"{previous} accepted your request: the controls are yours.",
            "released": f"{previous} closed their tab: the controls are yours.",
            "lost": f"{previous}'s tab lost its connection: the controls are yours."}.get(
        how, "The controls are yours.")


def taken_text(how: str, to: str) -> str:
    """Told to the tab that had control, or whose request ended, when `to` took it."""
    if how == "forced":
        return f"{to} took control without asking (an override)."
    if how == "lost":
        return f"{to} took control: this tab did not answer for a few seconds."
    return f"{to} took control; your request ended."


def handover_feed(how: str, to: str, previous: str | None) -> tuple[str, str]:
    """(who, what) of the feed line for control moving (names as `who()` gives them)."""
    if how == "accepted" and previous:
        return previous, f"handed control to {to}"
    if how == "released" and previous:
        return previous, f"closed the tab; {to}, who was asking, has control"
    if how == "lost" and previous:
        return to, f"took control: {previous}'s tab lost its connection"
    if how == "forced" and previous:
        return to, f"took control from {previous} without asking (override)"
    return to, "took control"


def force_history(to: str, previous: str) -> str:
    """The history message of a supervisor's override (`client` strings, both names)."""
    return f"control taken without asking: {to} took it from {previous}"


# ------------------------------------------------------------------ the therapy panel
#: Folder titles.
PATIENT_FOLDER = "Patient"
SESSION_FOLDER = "Session"
DESIGN_FOLDER = "Design an exercise"
#: The patient picker and its buttons.
PATIENT_LABEL = "Patient"
PATIENT_HINT = "The patient whose range of motion and exercises the panel shows."
NO_PATIENT = "(choose a patient)"
NEW_PATIENT_LABEL = "New patient"
EDIT_PATIENT_LABEL = "Edit this patient"
#: The patient form (a window over the page).
CODE_LABEL = "Patient code"
CODE_HINT = "A pseudonym, e.g. P-014: no names or other personal data."
NOTES_LABEL = "Notes"
NOTES_HINT = "Free notes for the therapists (no personal data)."
REACH_INTRO = ("**Reach**: where the patient's hand may go, in cm from a start point, and how "
               "fast. Move the hand to the start point, press **Set the start point here**, then "
               "say how far it may go each way.")
START_LABEL = "Start point (cm)"
START_HINT = ("Where the region starts, in cm from the foot of the robot: forward, left, up. "
              "Set it by moving the hand there and pressing the button below; empty: no reach "
              "(the engineer's joint ranges below are used).")
SET_START_LABEL = "Set the start point here"
SET_START_HINT = "Takes the hand's position now as the start point."
#: The region's six sides: the form's label of how far the hand may go each way.
EXTENT_LABELS = {"forward": "Forward (cm)", "back": "Back (cm)", "left": "Left (cm)",
                 "right": "Right (cm)", "up": "Up (cm)", "down": "Down (cm)"}
EXTENT_HINT = "How far the hand may go from the start point this way, in cm (0 to 50)."
HAND_SPEED_LABEL = "Top hand speed (cm/s)"
HAND_SPEED_HINT = ("The fastest the patient's hand may move, in cm per second. Exercises faster "
                   "than this are refused, saying which period to choose.")
ENGINEER_RANGES_FOLDER = "Engineer: joint ranges"
RANGE_SUFFIX = " range (deg)"
RANGE_HINT = ("The angles this joint may reach, lowest to highest, in degrees, e.g. -20 to 20. "
              "The arm never leaves this range while the patient's session runs. Worked out "
              "from the reach when one is set; typed here, these are the ones kept.")
SPEED_LABEL = "Top speed (deg/s)"
SPEED_HINT = ("The fastest any joint may turn for this patient, in degrees per second. A joint "
              "whose own top speed is lower keeps its own.")
SAVE_PATIENT_LABEL = "Save the patient"
CANCEL_LABEL = "Cancel"
#: The session.
GOAL_LABEL = "Goal of this session"
GOAL_SHOWN = "Goal"
GOAL_HINT = ("Optional, one line: what this session aims at, e.g. reach 5 cm further forward "
             "than last week. It is shown while the session runs and on top of its report.")
START_SESSION_LABEL = "Start the session"
START_SESSION_HINT = ("Records everything from now on. The arm first moves to a still posture "
                      "inside the patient's range and waits there; then play an exercise.")
END_SESSION_LABEL = "End the session"
END_SESSION_HINT = "Stops the recording; the report is made in the background."
REPORT_LINK = "Open the report"
PROGRESS_LINK = "Patient's progress"
#: The exercise design form.
SHAPE_LABEL = "Shape"
SHAPES = ("circle", "line", "figure-eight")
SIZE_LABEL = "Size (cm)"
SIZE_HINT = "circle: its radius; line: its length; figure-eight: its width. In centimetres."
CENTRE_LABEL = "Centre (cm)"
CENTRE_HINT = ("Where the middle of the shape is, from the foot of the robot, in centimetres: "
               "forward, left, up (x, y, z), e.g. 60, 0, 50.")
PLANE_LABEL = "Plane"
PLANES = ("horizontal", "vertical", "tilted")
PLANE_HINT = ("horizontal: like a table top. vertical: facing the robot. tilted: a table top "
              "whose far side is raised by the tilt angle.")
TILT_LABEL = "Tilt (deg)"
TILT_HINT = "Only for a tilted plane: 0 is horizontal, 90 vertical; a positive tilt raises the far side."
DIRECTION_LABEL = "Line direction"
DIRECTIONS = ("forward and back", "side to side", "up and down")
DIRECTION_HINT = "Only for a line: the way the hand goes, there and back."
DESIGN_PERIOD_LABEL = "Time for one repetition (s)"
DESIGN_PERIOD_HINT = "Seconds for one lap of the shape (the period); it can be changed when playing."
NAME_LABEL = "Exercise name"
NAME_HINT = ("How the exercise is listed, e.g. circle 7 cm; written in lower case with _ for "
             "spaces. Left empty, it is made from the shape and size.")
PREVIEW_LABEL = "Preview"
PREVIEW_HINT = ("Works the exercise out for this patient and draws it, dashed purple, in the "
                "3D view. Nothing moves and nothing is saved.")
SAVE_EXERCISE_LABEL = "Save the exercise"
SAVE_EXERCISE_HINT = "Saves the exercise to the patient; it can then be played, now and later."
SAVED_LABEL = "Saved exercise"
SAVED_HINT = "The exercises saved to the patient (Design an exercise saves new ones)."
NONE_SAVED = "(none saved yet)"
PLAY_PERIOD_LABEL = "Play at (s per repetition)"
PLAY_PERIOD_HINT = "Seconds for one repetition; above the fastest safe period for this patient."
PLAY_LABEL = "Play"
PLAY_HINT = "The arm moves to the exercise and plays it (also after the start of a session)."
SETS_FOLDER = "Sets"
SETS_COUNT_LABEL = "Number of sets"
SETS_REPETITIONS_LABEL = "Repetitions per set"
SETS_REST_LABEL = "Rest between sets (s)"
SETS_REST_HINT = "The arm holds still where it is for this long between two sets."
SETS_LABEL = "Play as sets"
SETS_HINT = ("Plays the saved exercise picked above, at the period above, as sets of repetitions "
             "with a rest between them; needs a running session. Stop pauses, Resume goes on.")


def degrees_text(value: float) -> str:
    """An angle in degrees as typed: at most one decimal, no trailing zeros (`-20`, `12.5`)."""
    return f"{round(float(value), 1):g}"


def elapsed_text(seconds: float) -> str:
    """`4:05` (minutes:seconds) or `1:02:03` for a session's running time."""
    s = max(0, int(seconds))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def build_text(t_min: float, fit_error_mm: float, period: float) -> str:
    """What a built exercise allows, in words: the fastest safe period and how exactly the arm
    can follow the drawn shape (fit error, mm); T_min is the hint line."""
    return (f"Fastest safe period for this patient: **{math.ceil(t_min * 10) / 10:.1f} s** "
            f"(designed at {period:g} s). The arm follows the drawn shape within "
            f"{fit_error_mm:.2f} mm.<br/><small>T<sub>min</sub> = {t_min:.2f} s, fit error "
            f"{fit_error_mm:.3f} mm</small>")


def escape_markdown(text: str) -> str:
    """Markdown-safe text for a GUI markdown element (names and messages come from users)."""
    out = str(text).replace("\\", "\\\\")
    for ch in "*_`[]<>#|":
        out = out.replace(ch, "\\" + ch)
    return out
