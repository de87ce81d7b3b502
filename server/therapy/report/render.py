"""A session's report and a patient's trend, put together: measures, figures written, HTML page.

Plain functions, meant for a worker thread or process (never the real-time loop or the event
loop): `render_session_report` measures a recording's exercises (`measures`), writes their
figures (`figures`) into a folder and returns the page (`pages`) that links them and the CSV;
`render_patient_trend` plots a patient's sessions (one panel per measure) and lists them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from server.therapy.report.figures import plot_joints, plot_path, plot_speed, plot_trend
from server.therapy.report.kinematics import arm_trace
from server.therapy.report.measures import ExerciseSegment, SessionMetrics, SessionSummary, session_metrics
from server.therapy.report.pages import SessionEvent, session_page, trend_page
from server.therapy.report.recording import Recording

if TYPE_CHECKING:
    from cpg import JointLimits
    from motions.robots import Robot

#: an exercise's figures, by kind: ex<k>_<kind>.png
FIGURE_KINDS = ("joints", "path", "speed")


@dataclass(frozen=True)
class SessionReport:
    """What `render_session_report` made: the measures, the PNG files written (paths), the HTML page."""

    metrics: SessionMetrics
    figures: tuple[str, ...]
    html: str


def render_session_report(rec: Recording, segments: Sequence[ExerciseSegment], limits: JointLimits, robot: Robot,
                          out_dir: str, *, title: str = "Session report", patient: str = "", label: str = "",
                          csv_href: str = "recording.csv", img_prefix: str = "",
                          robot_limits: JointLimits | None = None, events: Sequence[SessionEvent] = (),
                          started: float | None = None, clinic: str = "",
                          therapist: str = "", goal: str | None = None) -> SessionReport:
    """Measures, figures and the HTML page of one session.

    Args:
        rec, segments, limits, robot: as `session_metrics` (limits: the patient's, rad).
        out_dir: folder the PNG files are written to (created if missing): ex<k>_joints.png,
            ex<k>_path.png, ex<k>_speed.png for exercise k = 1, 2, ...
        title, patient, label: page heading, the patient's code, the session's label (e.g. its date).
        clinic, therapist: named on top of the page when given (ICPG_CLINIC; who started the
            session). goal: the session's goal, the line under them (None: none; the page
            served replaces it by the goal then, `server.therapy.report.pages.with_goal`).
        csv_href: the link to the recording CSV on the page. img_prefix: prepended to each PNG file
            name in the <img> tags (e.g. "figures/" or a URL path).
        robot_limits: the robot's cpg.JointLimits, drawn behind the patient's (None: not drawn).
        events: the history during the session (commands, refusals, program steps, faults),
            listed with their time from `started` (unix s; default the first event's).

    Returns:
        SessionReport(metrics, figures (absolute paths), html (a complete page, UTF-8 text)).
    """
    os.makedirs(out_dir, exist_ok=True)
    trace = arm_trace(rec, robot)
    sm = session_metrics(rec, segments, limits, robot, label=label, trace=trace)
    figures: list[str] = []
    names: list[dict[str, str]] = []
    for k, (seg, ex) in enumerate(zip(segments, sm.exercises), start=1):
        keep = (rec.t >= seg.t_start) & (rec.t <= seg.t_end)
        win = rec.window(seg.t_start, seg.t_end)
        files = {kind: f"ex{k}_{kind}.png" for kind in FIGURE_KINDS}
        names.append(files)
        figures.append(plot_joints(ex, limits, os.path.join(out_dir, files["joints"]), robot_limits=robot_limits))
        desired = None if seg.desired_path is None else np.asarray(seg.desired_path, dtype=np.float64)
        settled = seg.on_path(win)                  # the samples the measures measured
        hand = trace.points[keep][settled]
        target = desired if desired is not None else win.ee[settled]
        closed = seg.closed and desired is not None
        figures.append(plot_path(ex, hand, target, os.path.join(out_dir, files["path"]), closed=closed,
                                 t=win.t[settled], error_mm=ex.path_distances_mm,
                                 t0=float(win.t[0])))
        figures.append(plot_speed(ex, win.t, trace.speed[keep], ex.cycle_count,
                                  os.path.join(out_dir, files["speed"]),
                                  joining=win.moving & ~settled))
    page = session_page(sm, names, events, title=title, patient=patient, label=label, csv_href=csv_href,
                        img_prefix=img_prefix, started=started, clinic=clinic, therapist=therapist,
                        goal=goal)
    return SessionReport(sm, tuple(os.path.abspath(f) for f in figures), page)


@dataclass(frozen=True)
class TrendReport:
    """What `render_patient_trend` made: the PNG written and the HTML page."""

    figure: str
    html: str


def render_patient_trend(summaries: Sequence[SessionSummary], out_dir: str, *, patient: str = "",
                         report_links: Sequence[str] | None = None, img_prefix: str = "",
                         file_name: str = "trend.png",
                         goals: Sequence[str | None] | None = None) -> TrendReport:
    """A patient's page: the trend over sessions (one panel per measure) and a table of the sessions.

    summaries: oldest first (SessionMetrics.summary() of each session, or SessionSummary.from_dict
    of stored ones). report_links: one href per session (its report page), or None. goals: one
    per session (its goal, None for none), or None: a goal column when any is given.
    """
    os.makedirs(out_dir, exist_ok=True)
    figure = plot_trend(summaries, os.path.join(out_dir, file_name))
    for what, values in (("report links", report_links), ("goals", goals)):
        if values is not None and len(values) != len(summaries):
            raise ValueError(f"{len(values)} {what} for {len(summaries)} sessions")
    page = trend_page(summaries, img_prefix + file_name, patient=patient, report_links=report_links,
                      goals=goals)
    return TrendReport(os.path.abspath(figure), page)
