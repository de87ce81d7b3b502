"""What the therapy service answers: patients, saved exercises, built exercises and sessions as
JSON-ready dicts (TypedDicts, so the REST routes declare them as their response models and the
console reads the same keys), and the functions that make them from the stored records.

Units: limits per joint in rad and rad/s; a patient's reach in cm and cm/s; times in unix s;
t_min in s; fit errors in mm; paths as [[x, y, z], ...] in m.
"""

from __future__ import annotations

from typing_extensions import TypedDict  # pydantic needs this one below Python 3.12

from server.records import JSONObject, JSONValue
from server.storage.therapy import ExerciseRecord, PatientRecord, SessionRecord
from server.therapy.reach import Reach, stored_reach


class ExerciseBrief(TypedDict):
    """An exercise saved to a patient, in a patient's list: `shape` and `period` (s) as in
    its form."""

    name: str
    description: str
    shape: JSONValue
    period: JSONValue
    t_min: float
    fit_error_mm: float


class SavedExercise(ExerciseBrief):
    """A saved exercise in full: its form (`spec`), the designed path ([[x, y, z], ...] m) and
    whether the motions hold it now (`playable`; a session start adds it again)."""

    spec: JSONObject
    path: list[list[float]]
    playable: bool


class PatientView(TypedDict):
    """A patient: limits {"lower", "upper", "max_velocity"} (n numbers each, rad and rad/s:
    derived from `reach` when the patient has one and no joint ranges were given), `reach` (the
    region the hand may go, cm, and the top hand speed, cm/s; null when the patient was given
    joint ranges only), the last exercise form used (null when none), `session` (their running
    session's id, or null) and their saved exercises."""

    id: int
    code: str
    notes: str
    limits: dict[str, list[float]]
    reach: Reach | None
    last_exercise: JSONObject | None
    station: str
    created: float
    updated: float
    session: int | None
    exercises: list[ExerciseBrief]


class PatientDeleted(TypedDict):
    id: int
    deleted: bool
    sessions_deleted: int


class ExerciseBuilt(TypedDict):
    """A built exercise: T_min under the patient's limits and under the robot's (s), the fit
    error (mm), the period it plays at (s), its Fourier harmonics and the designed path
    ([[x, y, z], ...] m, for a preview)."""

    name: str
    patient: int
    description: str
    t_min: float
    t_min_robot: float
    fit_error_mm: float
    period: float
    harmonics: int
    path: list[list[float]]


class SkippedExercise(TypedDict):
    """A saved exercise a session start could not add to the motions, and why."""

    name: str
    reason: str


class SessionView(TypedDict):
    """A session: state (running, reporting, reported, failed), times (unix s; `ended` null
    while it runs), its `goal` (one line of the therapist's, null when none), the limits in
    force, samples recorded (`rows`) and lost, the reason it has no report (`error`), and once
    reported its summary and per-exercise measures."""

    id: int
    patient: int
    station: str
    state: str
    started: float
    ended: float | None
    goal: str | None
    limits: dict[str, list[float]]
    rows: int
    lost: int
    error: str | None
    summary: JSONObject | None
    exercises: list[JSONObject]
    report_url: str
    recording_url: str


class SessionStarted(SessionView):
    """A session just started, with the saved exercises that could not be added."""

    exercises_skipped: list[SkippedExercise]


def exercise_brief(e: ExerciseRecord) -> ExerciseBrief:
    return {"name": e.name, "description": e.description, "shape": e.spec.get("shape"),
            "period": e.spec.get("period"), "t_min": e.t_min, "fit_error_mm": e.fit_error_mm}


def patient_view(p: PatientRecord, exercises: list[ExerciseRecord],
                 session: int | None) -> PatientView:
    """A patient as the API answers it; `session`: the id of their running session, or None."""
    return {"id": p.id, "code": p.code, "notes": p.notes, "limits": p.limits,
            "reach": stored_reach(p.reach), "last_exercise": p.last_exercise or None,
            "station": p.station, "created": p.created, "updated": p.updated, "session": session,
            "exercises": [exercise_brief(e) for e in exercises]}


def session_view(s: SessionRecord) -> SessionView:
    """A session as the API answers it (`rows` and `lost` as stored)."""
    base = f"/api/sessions/{s.id}"
    metrics = s.metrics or {}
    return {"id": s.id, "patient": s.patient_id, "station": s.station, "state": s.state,
            "started": s.started, "ended": s.ended, "goal": s.goal, "limits": s.limits,
            "rows": s.rows, "lost": s.lost, "error": s.error, "summary": s.summary,
            "exercises": metrics.get("exercises", []),
            "report_url": f"{base}/report", "recording_url": f"{base}/recording.csv"}


__all__ = ["ExerciseBrief", "ExerciseBuilt", "PatientDeleted", "PatientView", "SavedExercise",
           "SessionStarted", "SessionView", "SkippedExercise", "exercise_brief", "patient_view",
           "session_view"]
