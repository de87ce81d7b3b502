"""Session reports: a recording and its exercise segments -> measures, PNG figures and an HTML page.

Plain functions, meant for a worker thread or process (never the real-time loop or the event
loop), one job per module:

- `recording`: `read_recording` / `parse_recording` of the service's recording CSV (the
  recording of `cpg.schema`) into a `Recording` of numpy arrays;
- `kinematics`: `arm_trace`, the arm measured (end effector and its speed, by Pinocchio);
- `measures`: `exercise_metrics`, `session_metrics` (the measures of `server.therapy.metrics`
  per exercise and for the session), `SessionSummary` (a point of a patient's trend);
- `figures`: the PNG figures (matplotlib, Agg backend, no pyplot state);
- `pages`: the HTML pages, from the Jinja2 templates in server/therapy/templates/;
- `render`: `render_session_report` (measures, figures and page of a session) and
  `render_patient_trend` (a patient's sessions, one panel per measure).

The arm measured: the measured joints mq (their end effector by the robot's forward kinematics,
its speed |J(mq) mdq| from the Jacobian); when any mq or mdq sample is missing (not finite), the
reference q, dq of the whole recording instead (and the report says so).
"""

from server.therapy.report.figures import DPI, plot_joints, plot_path, plot_speed, plot_trend
from server.therapy.report.kinematics import ArmTrace, arm_trace
from server.therapy.report.measures import (ExerciseMetrics, ExerciseSegment, SessionMetrics, SessionSummary,
                                            exercise_metrics, session_metrics)
from server.therapy.report.pages import FAULT_KINDS, MAX_EVENT_ROWS, SessionEvent
from server.therapy.report.recording import Recording, parse_recording, read_recording
from server.therapy.report.render import SessionReport, TrendReport, render_patient_trend, render_session_report

__all__ = [
    "ArmTrace", "DPI", "ExerciseMetrics", "ExerciseSegment", "FAULT_KINDS", "MAX_EVENT_ROWS", "Recording",
    "SessionEvent", "SessionMetrics", "SessionReport", "SessionSummary", "TrendReport", "arm_trace",
    "exercise_metrics", "parse_recording", "plot_joints", "plot_path", "plot_speed", "plot_trend",
    "read_recording", "render_patient_trend", "render_session_report", "session_metrics",
]
