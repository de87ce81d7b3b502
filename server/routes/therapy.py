"""Therapy: patients, live-designed exercises, sessions and their reports (`server.therapy.service`).

Every call here needs the bearer token when ICPG_TOKEN is set, reads included: they show
patient data. Patients are pseudonymous (a code and free notes); their limits are per joint in
rad and rad/s, inside the robot's (GET /api/robot), given or derived from their reach (a region
around a start point in cm and a top hand speed in cm/s).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

from fastapi import APIRouter, Body, Depends, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from server.records import ExerciseSet, JSONObject
from server.routes import schemas
from server.routes.deps import AuthDep, ClientDep
from server.therapy.csp import page_headers
from server.therapy.reach import Reach
from server.therapy.downloads import file_chunks, gzip_chunks, recording_download
from server.therapy.goal import Goal
from server.therapy.service import TherapyService, not_started
from server.therapy.views import (ExerciseBuilt, PatientDeleted, PatientView, SavedExercise,
                                  SessionStarted, SessionView)

if TYPE_CHECKING:
    from motions.exercises import Exercise

_ERRORS: dict[int | str, dict[str, object]] = {
    401: {"model": schemas.Error, "description": "missing or wrong bearer token"},
    404: {"model": schemas.Error, "description": "no such patient, session or file"},
    409: {"model": schemas.Error, "description": "conflicts with the current state (a session "
                                                 "runs, a name or code is taken)"},
    422: {"model": schemas.Error, "description": "invalid value (names the field; an exercise "
                                                 "refusal names, in cm, the part of the shape "
                                                 "outside the patient's reach, or the joint and "
                                                 "the limit)"},
    503: {"model": schemas.Error, "description": "the runtime, the database or the build worker "
                                                 "is unavailable; nothing was changed"},
}

router = APIRouter(prefix="/api", tags=["therapy"], dependencies=[AuthDep], responses=_ERRORS)

Id = Annotated[int, Path(ge=1, le=2**62, description="id")]
FigureName = Annotated[str, Path(max_length=200, description="a PNG file of the page")]
Joints = Annotated[list[schemas.FiniteFloat], Field(min_length=1, max_length=64)]
_HTML = {"content": {"text/html": {}}}
_PNG = {"content": {"image/png": {}}}
_CSV = {"content": {"text/csv": {}}}
_GZIP = {"content": {"application/gzip": {}}}


async def get_service(request: Request) -> TherapyService:
    """The app's therapy service (`server.app.create_app`), or 503 until it has started."""
    service: TherapyService = request.app.state.therapy
    if not service.started:
        raise not_started()
    return service


ServiceDep = Annotated[TherapyService, Depends(get_service)]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Limits(_Body):
    """A patient's range of motion: per joint, rad (lower < upper, inside the robot's) and the
    speed limit, rad/s (at most the robot's)."""

    lower: Joints
    upper: Joints
    max_velocity: Joints


Code = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
                            description="pseudonymous code (letters, digits, _ . -), unique")]
Notes = Annotated[str, Field(max_length=4000, description="free notes (no personal data)")]


class PatientCreate(_Body):
    """A new patient: their `reach` (the therapist's way: the joint limits are derived from it)
    or their joint `limits` (the engineer's way); limits given beside a reach are the ones
    kept."""

    code: Code
    notes: Notes = ""
    limits: Limits | None = None
    reach: Reach | None = None

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "code": "P-0042", "notes": "left shoulder, week 3",
        "reach": {"start_cm": [50, 0, 40], "forward_cm": 15, "back_cm": 5, "left_cm": 10,
                  "right_cm": 10, "up_cm": 12, "down_cm": 5, "top_speed_cm_s": 20}}, {
        "code": "P-0043", "notes": "joint ranges set by the engineer",
        "limits": {"lower": [-0.2, 0.3, -0.1, -1.7, -0.1, 0.9, -0.2],
                   "upper": [0.2, 0.9, 0.1, -0.8, 0.1, 1.5, 0.2],
                   "max_velocity": [0.35, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35]}}]})


class PatientUpdate(_Body):
    """What to change (fields left out stay as they are): a new `reach` derives new limits
    (unless `limits` are given too); `"reach": null` forgets the reach (the limits stay)."""

    code: Code | None = None
    notes: Notes | None = None
    limits: Limits | None = None
    reach: Reach | None = None


class SessionSets(_Body):
    """A program of sets: each set an exercise at a period for a number of repetitions or
    minutes, with a rest between sets (the arm holds the posture it reached)."""

    sets: Annotated[list[ExerciseSet], Field(min_length=1, max_length=100)]
    rest_s: Annotated[float, Field(ge=0, le=3600, allow_inf_nan=False,
                                   description="rest between two sets, s")] = 0.0

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "sets": [{"exercise": "circle_7cm", "period": 8, "repetitions": 10},
                 {"exercise": "circle_7cm", "period": 6, "minutes": 2}], "rest_s": 20}]})


class SessionCreate(_Body):
    """A session to start for `patient`, with its `goal` (optional)."""

    patient: Annotated[int, Field(strict=True, ge=1, le=2**62, description="patient id")]
    goal: Goal = None

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"patient": 1, "goal": "reach 5 cm further forward than last week"}, {"patient": 1}]})


class SessionChange(_Body):
    """What to change of a session: its `goal` (a string, or null or "" for none)."""

    goal: Goal = Field(description="the session's new goal (null or \"\": none)")

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"goal": "lift the cup to shoulder height twice in a row"}, {"goal": None}]})


class SetsStarted(schemas.ProgramResult):
    """The program of sets started (GET /api/program follows it) in session `session`."""

    session: int


# ---------------------------------------------------------------------- patients
@router.get("/patients", response_model=list[PatientView])
def list_patients(service: ServiceDep) -> list[PatientView]:
    """Every patient: id, code, notes, limits, last exercise parameters, saved exercises, and
    `session` (the id of their running session, or null)."""
    return service.list_patients()


@router.post("/patients", status_code=201, response_model=PatientView)
def create_patient(body: PatientCreate, service: ServiceDep, client: ClientDep) -> PatientView:
    """A new patient (201 with its `id` and `limits`, derived from the `reach` when no limits
    are given); 422 naming the field (a limit outside the robot's names the joint; a reach the
    arm cannot cover names where, in cm); 409 when the code is taken."""
    return service.create_patient(body.code, body.notes, body.limits, reach=body.reach,
                                  client=client)


@router.get("/patients/{patient_id}", response_model=PatientView)
def get_patient(patient_id: Id, service: ServiceDep) -> PatientView:
    return service.get_patient(patient_id)


@router.put("/patients/{patient_id}", response_model=PatientView)
def update_patient(patient_id: Id, body: PatientUpdate, service: ServiceDep,
                   client: ClientDep) -> PatientView:
    """Change the code, notes, reach and/or limits (a new reach derives new limits); new
    limits of a patient whose session runs apply at once (the arm moves inside them first)."""
    drop_reach = "reach" in body.model_fields_set and body.reach is None
    return service.update_patient(patient_id, code=body.code, notes=body.notes,
                                  limits=body.limits, reach=body.reach, drop_reach=drop_reach,
                                  client=client)


@router.delete("/patients/{patient_id}", response_model=PatientDeleted)
def delete_patient(patient_id: Id, service: ServiceDep, client: ClientDep) -> PatientDeleted:
    """Delete the patient with their saved exercises, sessions and reports (409 while their
    session runs)."""
    return service.delete_patient(patient_id, client=client)


@router.get("/patients/{patient_id}/exercises", response_model=list[SavedExercise])
def patient_exercises(patient_id: Id, service: ServiceDep) -> list[SavedExercise]:
    """The exercises saved to the patient: the form they were built from (`spec`), the
    designed path (`path`, [[x, y, z], ...] m, for a preview), T_min (s), the fit error (mm),
    and whether they are playable now (they are added again when a session starts)."""
    return service.patient_exercises(patient_id)


@router.get("/patients/{patient_id}/report", response_class=HTMLResponse, responses={200: _HTML})
def patient_report(patient_id: Id, service: ServiceDep,
                   inline: Annotated[bool, Query(description="embed the figure in the page "
                                                             "(false: link figures/trend.png)")] = True
                   ) -> HTMLResponse:
    """The patient's page: the trend over their reported sessions, one panel per measure, and
    a table linking each session's report."""
    return HTMLResponse(service.patient_report(patient_id, inline=inline),
                        headers=page_headers(inline=inline))


@router.get("/patients/{patient_id}/figures/{name}", response_class=FileResponse,
            responses={200: _PNG})
def patient_figure(patient_id: Id, name: FigureName, service: ServiceDep) -> FileResponse:
    return FileResponse(service.patient_figure(patient_id, name), media_type="image/png")


# ---------------------------------------------------------------------- exercises
def _invalid(errors: list[dict[str, object]]) -> RequestValidationError:
    return RequestValidationError(errors)


def _spec_errors(exc: ValidationError) -> list[dict[str, object]]:
    """The form's errors as the body's (`loc` from "body", the shape's union tag left out)."""
    out: list[dict[str, object]] = []
    for err in exc.errors():
        loc = list(err.get("loc", ()))
        if loc and loc[0] in ("circle", "line", "figure_eight"):
            loc = loc[1:]                 # the union's tag: the field is what follows
        item: dict[str, object] = {"type": err.get("type"), "loc": ["body", *loc],
                                   "msg": err.get("msg", "")}
        if "input" in err:
            item["input"] = err["input"]
        out.append(item)
    return out


ExerciseBody = Annotated[JSONObject, Body(
    description="{\"patient\": id, \"name\", \"shape\": circle | line | figure_eight, "
                "\"radius\" (m, circle), \"length\" and \"direction\" (line), \"size\" (m, "
                "figure_eight), \"centre\" [x, y, z] (m), \"plane\": horizontal | vertical | "
                "tilted, \"tilt_deg\" (tilted), \"period\" (s), optional \"samples\", "
                "\"tolerance_mm\", \"max_harmonics\"}",
    examples=[{"patient": 1, "name": "circle_7cm", "shape": "circle", "radius": 0.07,
               "centre": [0.6, 0.0, 0.5], "plane": "tilted", "tilt_deg": 30, "period": 8}])]


@router.post("/exercises", status_code=201, response_model=ExerciseBuilt)
def build_exercise(service: ServiceDep, client: ClientDep, body: ExerciseBody) -> ExerciseBuilt:
    """Build an exercise against the patient's limits (in the build worker), add it to
    /api/motions (POST /api/command plays it) and save it to the patient. 201: {name, t_min (s,
    the patient's), fit_error_mm, path ([[x, y, z], ...] m, the preview), description, ...};
    422 naming the field, or (refused) the point, the joint and the limit; 409: name taken."""
    patient, spec = _parse_exercise(body)
    return service.build_exercise(patient, spec, client=client)


@router.post("/exercises/preview", response_model=ExerciseBuilt)
def preview_exercise(service: ServiceDep, client: ClientDep, body: ExerciseBody) -> ExerciseBuilt:
    """The same build and checks as POST /api/exercises, answered (200, same fields) without
    adding or saving anything: for a form whose path is drawn while it is being designed."""
    patient, spec = _parse_exercise(body)
    return service.build_exercise(patient, spec, client=client, preview=True)


def _parse_exercise(body: JSONObject) -> tuple[int, Exercise]:
    """(patient id, exercise spec) of a body, or a 422 naming the field."""
    data = dict(body)
    patient = data.pop("patient", None)
    if patient is None:
        raise _invalid([{"type": "missing", "loc": ["body", "patient"],
                         "msg": "Field required: the patient's id"}])
    if isinstance(patient, bool) or not isinstance(patient, int) or not 1 <= patient <= 2**62:
        raise _invalid([{"type": "int_type", "loc": ["body", "patient"],
                         "msg": "must be a patient id (an integer >= 1)", "input": patient}])
    from motions.exercises import parse_exercise

    try:
        return patient, parse_exercise(data)
    except ValidationError as exc:
        raise _invalid(_spec_errors(exc)) from None


# ---------------------------------------------------------------------- sessions
@router.get("/sessions", response_model=list[SessionView])
def list_sessions(service: ServiceDep,
                  patient: Annotated[int | None, Query(ge=1, le=2**62)] = None) -> list[SessionView]:
    """Sessions, oldest first (one patient's with ?patient=id)."""
    return service.list_sessions(patient)


@router.post("/sessions", status_code=201, response_model=SessionStarted)
def start_session(body: SessionCreate, service: ServiceDep, client: ClientDep) -> SessionStarted:
    """Start a session for the patient (201 with its `id`): the patient's limits become the
    bounds (the arm moves inside them first), their saved exercises are added to the motions,
    and the reference and the measured arm are recorded (ICPG_RECORD_RATE Hz). `goal`: what the
    session aims at, one line shown on the console and on top of the report (PATCH changes it
    later). One session at a time (409)."""
    return service.start_session(body.patient, goal=body.goal, client=client)


@router.patch("/sessions/{session_id}", response_model=SessionView)
def change_session(session_id: Id, body: SessionChange, service: ServiceDep,
                   client: ClientDep) -> SessionView:
    """Change the session's `goal` (required; null or "" clears it), while it runs or after it
    ended: the session's views answer it at once, and its report page shows it the next time
    it is served (the stored page is not made again). 404: no such session; 422: the goal is
    not a string or has more than 300 characters once cleaned."""
    return service.set_session_goal(session_id, body.goal, client=client)


@router.post("/sessions/{session_id}/sets", response_model=SetsStarted)
def run_sets(session_id: Id, body: SessionSets, service: ServiceDep,
             client: ClientDep) -> JSONObject:
    """Play a program of sets in the running session: each set plays its exercise at its
    period (T_min is the patient's) for its repetitions (cycles of the phase; a Stop does not
    count) or minutes, then the arm rests `rest_s` s; after the last set it rests. Every set is
    checked before anything runs (422 naming the set); GET /api/program shows the progress,
    DELETE /api/program ends it early. 409 when the session is not running, or while the arm
    still moves inside the patient's limits after the session start."""
    return service.run_sets(session_id, body.sets, rest_s=body.rest_s, client=client)


@router.get("/sessions/{session_id}", response_model=SessionView)
def get_session(session_id: Id, service: ServiceDep) -> SessionView:
    """The session: state (running, reporting, reported, failed), times, limits, samples
    recorded, and once reported its summary and per-exercise measures."""
    return service.get_session(session_id)


@router.post("/sessions/{session_id}/end", response_model=SessionView)
def end_session(session_id: Id, service: ServiceDep, client: ClientDep) -> SessionView:
    """End the running session: the robot's limits again, the recording closed, the report
    made in the background (GET /api/sessions/{id} says when: state `reported`)."""
    return service.end_session(session_id, client=client)


@router.get("/sessions/{session_id}/report", response_class=HTMLResponse,
            responses={200: _HTML, 202: {"description": "being made: a page that reloads itself",
                                         **_HTML}})
def session_report(session_id: Id, service: ServiceDep,
                   inline: Annotated[bool, Query(description="embed the figures in the page, so "
                                                             "it can be saved whole (false: link "
                                                             "figures/<file>)")] = True
                   ) -> HTMLResponse:
    """The session's report: per exercise the duration, repetitions, range of motion against
    the patient's limits, path error, peak speed and smoothness (SPARC), with PNG figures
    (`figures/<file>`, relative to this page) and a link to the recording."""
    status, page = service.report_html(session_id, inline=inline)
    return HTMLResponse(page, status_code=status, headers=page_headers(inline=inline))


@router.get("/sessions/{session_id}/figures/{name}", response_class=FileResponse,
            responses={200: _PNG})
def session_figure(session_id: Id, name: FigureName, service: ServiceDep) -> FileResponse:
    return FileResponse(service.session_figure(session_id, name), media_type="image/png")


@router.get("/sessions/{session_id}/recording.csv", response_class=StreamingResponse,
            responses={200: _CSV})
def session_recording(session_id: Id, service: ServiceDep) -> StreamingResponse:
    """The session's recording (t from the session's start, phase, motion, period, q, dq, ddq,
    ee, mq, mdq, ... per sample at ICPG_RECORD_RATE Hz; about 2.8 MB a minute at 100 Hz), as
    far as it is written (a running session's grows), read from disk a chunk at a time."""
    path, size = recording_download(service, session_id)
    return StreamingResponse(file_chunks(path, size), media_type="text/csv", headers={
        "Content-Length": str(size),
        "Content-Disposition": f'attachment; filename="session-{session_id}.csv"'})


@router.get("/sessions/{session_id}/recording.csv.gz", response_class=StreamingResponse,
            responses={200: _GZIP})
def session_recording_gz(session_id: Id, service: ServiceDep) -> StreamingResponse:
    """The same recording as a gzip file (about 42 % of the bytes), compressed a chunk at a
    time while it is sent (so without Content-Length); `gunzip` gives the CSV."""
    path, size = recording_download(service, session_id)
    return StreamingResponse(gzip_chunks(path, size), media_type="application/gzip", headers={
        "Content-Disposition": f'attachment; filename="session-{session_id}.csv.gz"'})
