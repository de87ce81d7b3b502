"""Session reports (server.therapy.report): a synthetic two-exercise session -> measures, figures, HTML."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from matplotlib.image import imread

from cpg import JointLimits
from motions.library import load_library
from motions.robots import load_robot
from server.therapy.report import (
    ExerciseSegment, SessionEvent, SessionSummary, parse_recording, read_recording, render_patient_trend, render_session_report,
)

ROBOT = load_robot("iiwa")
LIB = load_library("iiwa")
RATE = 100.0
LAG_S = 0.03          # the measured arm trails the reference by 30 ms ...
WOBBLE_RAD = 0.002    # ... and wobbles on joint 2 (about 1 mm at the hand)

# (motion, period s, start s, end s): a 2 s hold before each exercise
PLAN = (("horizontal_circle", 6.0, 2.0, 22.0), ("forward_line", 5.0, 24.0, 43.5))
END_S = 45.0


def _patient(share: float = 0.85) -> JointLimits:
    """The robot's range shrunk to `share` (0.85 holds both motions; 0.6 does not hold joints 4 and 6)."""
    lim = ROBOT.limits
    return JointLimits(lim.lower * share, lim.upper * share, lim.max_velocity)


def _session_csv() -> str:
    """The service's recording CSV of the plan: reference from the library motions, a lagging measured arm."""
    t = np.round(np.arange(0.0, END_S, 1.0 / RATE), 6)
    N, n = t.size, ROBOT.n
    phase, period = np.zeros(N), np.full(N, np.nan)
    motion = np.array(["centre"] * N, dtype=object)
    q, dq, ddq = np.zeros((N, n)), np.zeros((N, n)), np.zeros((N, n))
    mq, mdq = np.zeros((N, n)), np.zeros((N, n))
    hold = LIB.get("centre").motion.position
    q[:], mq[:] = hold, hold
    for name, T, t0, t1 in PLAN:
        m = LIB.get(name).motion
        on = (t >= t0) & (t < (PLAN[1][2] if name == PLAN[0][0] else END_S))
        run = on & (t <= t1)
        phi = t[run] - t0
        f, f1, f2, _ = m.evaluate_many(phi, T)
        q[run], dq[run], ddq[run] = f, f1, f2
        fm, fm1, _, _ = m.evaluate_many(phi - LAG_S, T)
        wob = WOBBLE_RAD * np.sin(2 * np.pi * 0.7 * t[run])
        mq[run], mdq[run] = fm, fm1
        mq[run, 1] += wob
        mdq[run, 1] += WOBBLE_RAD * 2 * np.pi * 0.7 * np.cos(2 * np.pi * 0.7 * t[run])
        phase[run], period[run], motion[run] = phi, T, name
        after = on & (t > t1)             # held where the exercise ended
        q[after], mq[after], phase[after] = q[run][-1], mq[run][-1], phi[-1]
    ee = ROBOT.forward_kinematics_many(q)
    cols = ["t", "phase", "motion", "period"]
    for prefix in ("q", "dq", "ddq"):
        cols += [f"{prefix}_{j}" for j in ROBOT.joint_names]
    cols += ["ee_x", "ee_y", "ee_z"] + [f"mq_{j}" for j in ROBOT.joint_names] + [f"mdq_{j}" for j in ROBOT.joint_names]
    lines = [",".join(cols)]
    for k in range(N):
        per = "" if math.isnan(period[k]) else repr(float(period[k]))
        rest = np.concatenate([q[k], dq[k], ddq[k], ee[k], mq[k], mdq[k]])
        lines.append(f"{float(t[k])!r},{float(phase[k])!r},{motion[k]},{per}," + ",".join(map(repr, rest.tolist())))
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    (out / "recording.csv").write_text(_session_csv())
    rec = read_recording(out / "recording.csv")
    segments = [ExerciseSegment("Circle 10 cm, horizontal", 2.0, 22.0, LIB.get("horizontal_circle").task_path(6.0),
                                settle_s=1.0),
                ExerciseSegment("Reach forward 20 cm", 24.0, 43.5, LIB.get("forward_line").task_path(5.0),
                                settle_s=1.0)]
    report = render_session_report(rec, segments, _patient(), ROBOT, str(out), patient="P-017",
                                   label="2026-12-16", robot_limits=ROBOT.limits)
    return rec, segments, report, out


def test_repetitions_match_the_elapsed_phase(session):
    rec, segments, report, _ = session
    for seg, ex in zip(segments, report.metrics.exercises):
        win = rec.window(seg.t_start, seg.t_end)
        expected = math.floor((win.phase[-1] - win.phase[0]) / win.period[0] + 1e-9)
        assert ex.repetitions == expected
    assert [e.repetitions for e in report.metrics.exercises] == [3, 3]  # 20 s / 6 s, 19.5 s / 5 s
    assert report.metrics.repetitions == 6
    assert [e.motion for e in report.metrics.exercises] == ["horizontal_circle", "forward_line"]


def test_measures_describe_the_measured_arm(session):
    _, _, report, _ = session
    circle, line = report.metrics.exercises
    assert circle.source == "measured"
    # a 10 cm circle in 6 s: 2 pi 10 / 6 = 10.5 cm/s
    assert circle.peak_speed_cm_s == pytest.approx(2 * math.pi * 10 / 6, rel=0.05)
    # the wobble of joint 2 moves the hand off the path by about a millimetre, never by much more
    assert 0.05 < circle.path_error_mean_mm < 3.0 and circle.path_error_max_mm < 5.0
    assert 0.05 < line.path_error_mean_mm < 3.0
    assert all(-4.0 < s < 0.0 for s in (circle.sparc, line.sparc))
    assert len(line.sparc_repetitions) >= 3
    # range of motion against the patient's limits: joint 1 sweeps the circle sideways
    assert 0.0 < circle.rom.share[0] < 1.0 and circle.rom.used[0] > math.radians(10)
    assert np.all(report.metrics.rom.share <= 1.0) and not report.metrics.rom.outside.any()


def test_figures_exist_and_are_not_blank(session):
    _, _, report, out = session
    assert len(report.figures) == 6
    for path in report.figures:
        img = imread(path)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 500, path
        gray = img[..., :3].mean(axis=2)
        assert gray.var() > 1e-3, f"{path} looks blank"
        assert (gray < 0.5).mean() > 0.002, f"{path} has almost nothing drawn"


def test_html_has_the_images_and_the_csv_link(session):
    _, _, report, out = session
    page = report.html
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert sorted(srcs) == sorted(p.rsplit("/", 1)[-1] for p in report.figures)
    for src in srcs:
        assert (out / src).is_file()
    assert 'href="recording.csv"' in page and "P-017" in page and "repetitions" in page


def test_patient_trend_has_one_panel_per_measure(session, tmp_path):
    _, _, report, _ = session
    first = report.metrics.summary()
    later = SessionSummary.from_dict({**first.to_dict(), "label": "2026-12-23", "repetitions": first.repetitions + 4,
                                      "path_error_mean_mm": first.path_error_mean_mm * 0.7, "sparc": None})
    trend = render_patient_trend([first, later], str(tmp_path), patient="P-017",
                                 report_links=["s1/report", "s2/report"])
    img = imread(trend.figure)
    assert img[..., :3].mean(axis=2).var() > 1e-3
    assert '<img src="trend.png"' in trend.html and 'href="s2/report"' in trend.html
    assert SessionSummary.from_dict(later.to_dict()) == later


def test_a_joint_outside_the_patients_range_is_flagged(session, tmp_path):
    rec, segments, _, _ = session
    narrow = render_session_report(rec, segments[:1], _patient(0.6), ROBOT, str(tmp_path))
    ex = narrow.metrics.exercises[0]
    assert list(np.flatnonzero(ex.rom.outside) + 1) == [4, 6]
    assert "Joints 4, 6 went outside the patient" in narrow.html


def test_bad_recordings_and_segments_are_refused():
    with pytest.raises(ValueError, match="no column"):
        parse_recording("t,phase\n0,0\n")
    with pytest.raises(ValueError, match="after t_start"):
        ExerciseSegment("x", 5.0, 5.0)
    with pytest.raises(ValueError, match="desired_path"):
        ExerciseSegment("x", 0.0, 5.0, np.zeros((4, 2)))


def test_the_report_lists_what_happened_and_counts_the_faults(session, tmp_path):
    rec, segments, _, _ = session
    t0 = 1_800_000_000.0
    events = [SessionEvent(t0 + 1.0, "command", True, "console Ann from 127.0.0.1:5000",
                           "horizontal_circle at 6 s", {"motion": "horizontal_circle",
                                                        "period": 6.0}),
              SessionEvent(t0 + 2.0, "hold", True, "console Ann from 127.0.0.1:5000",
                           "stopped: holding the posture at t = 447.058 s; program paused"),
              SessionEvent(t0 + 2.5, "program_step", True, "runtime", "vertical_circle at 6 s",
                           {"index": 2, "motion": "vertical_circle", "period": 6.0,
                            "set_index": 1}),
              SessionEvent(t0 + 3.5, "command", False, "rest 127.0.0.1:6000",
                           "period 1 s is at or below T_min = 4.2 s"),
              SessionEvent(t0 + 65.2, "fault", False, "runtime", "CPG output is not finite; "
                           "holding the last valid output")]
    page = render_session_report(rec, segments, _patient(), ROBOT, str(tmp_path), events=events,
                                 started=t0).html
    table = page.split("What happened", 1)[1]
    rows = re.findall(r"<tr(?: class=\"warn\")?><td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>"
                      r"<td>([^<]*)</td><td>([^<]*)</td></tr>", table)
    # in the console feed's words: no sample times, no entry indices
    assert rows == [("0:01.0", "command", "horizontal circle at 6 s", "console Ann", "done"),
                    ("0:02.0", "hold", "stopped (the arm holds its posture)", "console Ann",
                     "done"),
                    ("0:02.5", "program step", "set 2: vertical circle at 6 s", "runtime", "done"),
                    ("0:03.5", "command", "period 1 s is at or below T_min = 4.2 s",
                     "rest 127.0.0.1:6000", "refused"),
                    ("1:05.2", "fault", "CPG output is not finite; holding the last valid output",
                     "runtime", "fault")]
    assert table.count('<tr class="warn">') == 2
    assert re.search(r'<div class="v">1</div><div class="k">faults</div>', page)
    assert "1 fault during the session" in page
    quiet = render_session_report(rec, segments, _patient(), ROBOT, str(tmp_path)).html
    assert "No command, refusal or fault was recorded" in quiet and "fault during" not in quiet


def test_a_long_table_is_cut_but_never_hides_a_fault(session, tmp_path):
    """Past MAX_EVENT_ROWS rows the table keeps its first rows and every later fault, and says
    how many rows it left out (none of them a fault)."""
    from server.therapy.report.pages import MAX_EVENT_ROWS

    rec, segments, _, _ = session
    t0 = 1_800_000_000.0
    events = [SessionEvent(t0 + 0.1 * k, "command", True, "rest 127.0.0.1:6000", f"period {k}")
              for k in range(MAX_EVENT_ROWS + 200)]
    events.insert(MAX_EVENT_ROWS + 150, SessionEvent(t0 + 47.0, "runtime_died", False, "runtime",
                                                     "the runtime process died (signal 9)"))
    page = render_session_report(rec, segments, _patient(), ROBOT, str(tmp_path), events=events,
                                 started=t0).html
    table = page.split("What happened", 1)[1]
    assert "the runtime process died (signal 9)" in table
    assert table.count("<tr") == 1 + MAX_EVENT_ROWS + 1          # the heading, the first rows, the fault
    assert f"{MAX_EVENT_ROWS + 1} of {len(events)} rows shown" in table
    assert "200 more (none of them a fault)" in table


def test_report_dates_are_in_the_clinics_time_zone_and_say_which():
    """ICPG_TIME_ZONE (an IANA name) sets the zone of the dates on reports, the host's local
    zone by default; the zone's abbreviation is printed; an unknown name is refused at start."""
    from pydantic import ValidationError

    from server.config import Settings
    from server.therapy.report.pages import local_time

    t = 1_800_000_000.0                                # 2027-01-15 08:00 UTC
    assert local_time(t, "Europe/Rome") == "2027-01-15 09:00 CET"
    assert local_time(t, "America/New_York") == "2027-01-15 03:00 EST"
    assert local_time(t, "UTC") == "2027-01-15 08:00 UTC"
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d \S+", local_time(t))
    assert Settings(console=False, time_zone="Europe/Rome").time_zone == "Europe/Rome"
    with pytest.raises(ValidationError, match="unknown time zone 'Mars/Olympus'.*Europe/Rome"):
        Settings(console=False, time_zone="Mars/Olympus")


def test_durations_read_as_m_ss():
    from server.therapy.report.pages import duration_text

    assert [duration_text(s) for s in (0, 12.4, 59.6, 185, 3723, -3)] == \
        ["0:00", "0:12", "1:00", "3:05", "1:02:03", "0:00"]


def test_the_clinic_and_the_therapist_are_on_top_of_the_report(session, tmp_path):
    """ICPG_CLINIC and who started the session (its accepted `session` row in the history) head
    the page beside the patient's code."""
    from server.therapy.reports import started_by

    rec, segments, _, _ = session
    t0 = 1_800_000_000.0
    events = [SessionEvent(t0 - 5.0, "session", False, "http 10.0.0.9:5000", "refused"),
              SessionEvent(t0, "session", True, "console Ann from 127.0.0.1:5000",
                           "session 7 of patient 3 started"),
              SessionEvent(t0 + 1.0, "command", True, "console Bob from 127.0.0.1:5001", "x")]
    assert started_by(events) == "console Ann" and started_by(events[2:]) == ""
    page = render_session_report(rec, segments, _patient(), ROBOT, str(tmp_path), patient="P-017",
                                 label="2026-12-16", events=events, started=t0,
                                 clinic="Clinica San Luca", therapist=started_by(events)).html
    top = page.split("<h2", 1)[0]
    assert '<p class="sub">Clinica San Luca</p>' in top
    assert "patient P-017 · therapist console Ann · 2026-12-16" in top


def test_the_sessions_goal_is_on_top_of_the_report_as_text(session, tmp_path):
    """The goal's line is under the heading's (patient, therapist, date), autoescaped: a goal
    with markup in it is text on the page. `with_goal` puts the goal as it is now on the page
    when it is served (changed, cleared, or on a page made before goals)."""
    from server.therapy.report.pages import GOAL_END, GOAL_START, with_goal

    rec, segments, _, _ = session
    goal = 'reach 5 cm further <script>alert("x")</script> & back'
    page = render_session_report(rec, segments, _patient(), ROBOT, str(tmp_path), patient="P-017",
                                 label="2026-12-16", therapist="console Ann", goal=goal).html
    top = page.split('<div class="cards">', 1)[0]
    assert "patient P-017 · therapist console Ann · 2026-12-16</p>\n" + GOAL_START in top
    shown = ('<p class="goal"><b>Goal:</b> reach 5 cm further &lt;script&gt;alert(&#34;x&#34;)'
             '&lt;/script&gt; &amp; back</p>')
    assert GOAL_START + shown + GOAL_END in top
    assert "<script>alert" not in page and page.count("<script>") == 1      # the print button's
    # served later with another goal, with none, and a page made before goals with one
    changed = with_goal(page, "lift the cup to shoulder height")
    new = '<p class="goal"><b>Goal:</b> lift the cup to shoulder height</p>'
    assert changed.replace(new, shown) == page            # only the goal's line changed
    cleared = with_goal(page, None)
    assert GOAL_START + GOAL_END in cleared and 'class="goal"' not in cleared.split("</style>", 1)[1]
    without = render_session_report(rec, segments, _patient(), ROBOT, str(tmp_path),
                                    patient="P-017", label="2026-12-16").html
    assert GOAL_START + GOAL_END in without
    older = without.replace(GOAL_START + GOAL_END, "")
    assert GOAL_START not in older
    given = with_goal(older, "a <b>goal</b>")
    assert '2026-12-16</p>' + GOAL_START + '<p class="goal"><b>Goal:</b> a &lt;b&gt;goal&lt;/b&gt;</p>' in given
    assert with_goal("<p>no heading</p>", "x") == "<p>no heading</p>"


def test_the_patients_page_lists_each_sessions_goal(session, tmp_path):
    _, _, report, _ = session
    first = report.metrics.summary()
    later = SessionSummary.from_dict({**first.to_dict(), "label": "2026-12-23"})
    trend = render_patient_trend([first, later], str(tmp_path), patient="P-017",
                                 goals=[None, "reach <5 cm> further"])
    assert '<th class="goal">goal</th>' in trend.html
    assert '<td class="goal"></td>' in trend.html
    assert '<td class="goal">reach &lt;5 cm&gt; further</td>' in trend.html
    plain = render_patient_trend([first, later], str(tmp_path), patient="P-017", goals=[None, None])
    assert '<th class="goal">' not in plain.html
    with pytest.raises(ValueError, match="1 goals for 2 sessions"):
        render_patient_trend([first, later], str(tmp_path), goals=["x"])
