"""Therapy records on the history's database: patients, their saved exercises, sessions.

    from server.storage.therapy import PatientStore, SessionStore
    patients = PatientStore(history)          # same engine and station as the History
    pid = patients.create(code="P-0042", notes="", limits={...})
    sessions = SessionStore(history)

Patients are pseudonymous: a code and free notes, nothing else personal. Values are checked
by the caller (`server.therapy.service`); this module stores and reads them. Every failure of
the database is a `StorageError` naming it (the routes answer 503); a taken patient code or
exercise name is a `Conflict`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pydantic import JsonValue
from sqlalchemy import delete, func, insert, select, update
from sqlalchemy.exc import IntegrityError

from server.storage.models import PatientExerciseRow, PatientRow, TherapySessionRow
from server.storage.database import StorageError, short_error
from server.storage.store import History

if TYPE_CHECKING:
    from sqlalchemy.engine import RowMapping

__all__ = ["Conflict", "ExerciseRecord", "PatientRecord", "PatientStore", "SessionRecord",
           "SessionStore"]


class Conflict(Exception):
    """A unique value (patient code, exercise name) is taken."""


def _load(value: JsonValue, default: JsonValue = None) -> JsonValue:
    """A JSON column's value, or `default` for NULL or a cell that did not parse."""
    if value is None or (isinstance(value, dict) and set(value) == {"unreadable"}):
        return default
    return value


@dataclass(frozen=True)
class PatientRecord:
    """A stored patient. limits: {"lower", "upper", "max_velocity"} (n,) lists, rad and rad/s;
    last_exercise: the exercise parameters last used ({} when none); created/updated: unix s;
    reach: the region and top hand speed the limits were derived from (cm, cm/s: the JSON of
    `server.therapy.reach.Reach`), None when the patient was given joint ranges only."""

    id: int
    code: str
    notes: str
    limits: dict[str, list[float]]
    last_exercise: dict[str, JsonValue]
    station: str
    created: float
    updated: float
    reach: dict[str, JsonValue] | None = None


@dataclass(frozen=True)
class ExerciseRecord:
    """An exercise saved to a patient. spec: the form (JSON-ready); record: the motion-library
    record (`motions.library.entry_from_record` loads it); path: (M, 3) m as nested lists."""

    id: int
    patient_id: int
    name: str
    description: str
    spec: dict[str, JsonValue]
    record: dict[str, JsonValue]
    path: list[list[float]]
    t_min: float
    fit_error_mm: float
    created: float


@dataclass(frozen=True)
class SessionRecord:
    """A stored session (see `server.storage.models.TherapySessionRow` for the fields); goal:
    what it aims at, one line of text (None when none was given)."""

    id: int
    patient_id: int
    station: str
    state: str
    started: float
    ended: float | None
    limits: dict[str, list[float]]
    recording: str
    rows: int
    lost: int
    metrics: dict[str, JsonValue] | None
    summary: dict[str, JsonValue] | None
    error: str | None
    goal: str | None = None


class _Store:
    def __init__(self, history: History) -> None:
        self._engine = history.engine
        self.station = history.station
        self.where = history.where

    def _fail(self, exc: BaseException, what: str) -> StorageError:
        return StorageError(f"cannot {what} in {self.where}: {short_error(exc)}")


class PatientStore(_Store):
    """Patients and the exercises saved to them."""

    def create(self, *, code: str, notes: str, limits: dict[str, list[float]],
               reach: dict[str, JsonValue] | None = None) -> int:
        """A new patient (`reach`: None for joint ranges only); returns its id. Raises Conflict
        when the code is taken."""
        now = time.time()
        values = {"station": self.station, "code": code, "notes": notes, "limits": limits,
                  "reach": reach, "last_exercise": {}, "created": now, "updated": now}
        try:
            with self._engine.begin() as conn:
                return int(conn.execute(insert(PatientRow).values(**values)).inserted_primary_key[0])
        except IntegrityError:
            raise Conflict(f"a patient with code {code!r} exists already") from None
        except Exception as exc:  # noqa: BLE001 - one line naming the database
            raise self._fail(exc, "store the patient") from None

    def get(self, patient_id: int) -> PatientRecord | None:
        try:
            with self._engine.connect() as conn:
                row = conn.execute(select(PatientRow.__table__).where(
                    PatientRow.id == patient_id)).first()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "read the patient") from None
        return None if row is None else _patient(row._mapping)

    def list(self) -> list[PatientRecord]:
        """Every patient, by id."""
        try:
            with self._engine.connect() as conn:
                rows = conn.execute(select(PatientRow.__table__).order_by(PatientRow.id)).all()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "read the patients") from None
        return [_patient(r._mapping) for r in rows]

    def update(self, patient_id: int, **values: object) -> bool:
        """Change code, notes, limits, reach (None: no reach) and/or last_exercise; False when
        there is no such patient.
        Raises Conflict when the new code is taken."""
        stored = dict(values, updated=time.time())
        try:
            with self._engine.begin() as conn:
                result = conn.execute(update(PatientRow).where(PatientRow.id == patient_id)
                                      .values(**stored))
                return bool(result.rowcount)
        except IntegrityError:
            raise Conflict(f"a patient with code {values.get('code')!r} exists already") from None
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "update the patient") from None

    def delete(self, patient_id: int) -> bool:
        """Delete the patient with its exercises and sessions; False when there is none."""
        try:
            with self._engine.begin() as conn:
                conn.execute(delete(TherapySessionRow).where(
                    TherapySessionRow.patient_id == patient_id))
                conn.execute(delete(PatientExerciseRow).where(
                    PatientExerciseRow.patient_id == patient_id))
                result = conn.execute(delete(PatientRow).where(PatientRow.id == patient_id))
                return bool(result.rowcount)
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "delete the patient") from None

    def count(self) -> int:
        try:
            with self._engine.connect() as conn:
                return int(conn.execute(select(func.count()).select_from(PatientRow)).scalar_one())
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "count the patients") from None

    # ---------------------------------------------------------------- exercises
    def add_exercise(self, patient_id: int, *, name: str, description: str, spec: dict[str, JsonValue],
                     record: dict[str, JsonValue], path: list[list[float]], t_min: float,
                     fit_error_mm: float) -> int:
        """Save an exercise to a patient (and make its spec the patient's last used). Raises
        Conflict when the name is taken."""
        now = time.time()
        try:
            with self._engine.begin() as conn:
                row = conn.execute(insert(PatientExerciseRow).values(
                    patient_id=patient_id, station=self.station, name=name,
                    description=description, spec=spec, record=record,
                    path=path, t_min=float(t_min), fit_error_mm=float(fit_error_mm),
                    created=now)).inserted_primary_key[0]
                conn.execute(update(PatientRow).where(PatientRow.id == patient_id)
                             .values(last_exercise=spec, updated=now))
                return int(row)
        except IntegrityError:
            raise Conflict(f"an exercise named {name!r} exists already; choose another name") from None
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "store the exercise") from None

    def exercises(self, patient_id: int | None = None) -> list[ExerciseRecord]:
        """The saved exercises of a patient (every patient's with None), oldest first."""
        query = select(PatientExerciseRow.__table__).order_by(PatientExerciseRow.id)
        if patient_id is not None:
            query = query.where(PatientExerciseRow.patient_id == patient_id)
        try:
            with self._engine.connect() as conn:
                rows = conn.execute(query).all()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "read the exercises") from None
        return [_exercise(r._mapping) for r in rows]

    def exercise_named(self, name: str) -> ExerciseRecord | None:
        try:
            with self._engine.connect() as conn:
                row = conn.execute(select(PatientExerciseRow.__table__).where(
                    PatientExerciseRow.name == name)).first()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "read the exercise") from None
        return None if row is None else _exercise(row._mapping)


class SessionStore(_Store):
    """Therapy sessions of this station."""

    def create(self, patient_id: int, *, limits: dict[str, list[float]], started: float,
               goal: str | None = None) -> int:
        """A new running session (`goal`: its goal, cleaned by the caller; None for none); its
        recording path is set with `update` once known."""
        try:
            with self._engine.begin() as conn:
                return int(conn.execute(insert(TherapySessionRow).values(
                    patient_id=patient_id, station=self.station, state="running",
                    started=float(started), ended=None, limits=limits, recording="",
                    rows=0, lost=0, goal=goal)).inserted_primary_key[0])
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "store the session") from None

    def update(self, session_id: int, **values: object) -> bool:
        """Change the columns named (state, ended, rows, lost, metrics, summary, error, goal,
        recording); False when there is no such session."""
        try:
            with self._engine.begin() as conn:
                result = conn.execute(update(TherapySessionRow).where(
                    TherapySessionRow.id == session_id).values(**values))
                return bool(result.rowcount)
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "update the session") from None

    def get(self, session_id: int) -> SessionRecord | None:
        try:
            with self._engine.connect() as conn:
                row = conn.execute(select(TherapySessionRow.__table__).where(
                    TherapySessionRow.id == session_id)).first()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "read the session") from None
        return None if row is None else _session(row._mapping)

    def list(self, *, patient_id: int | None = None, states: tuple[str, ...] | None = None,
             station_only: bool = False) -> list[SessionRecord]:
        """Sessions by id (oldest first), optionally of one patient, in some states, or of this
        station only."""
        query = select(TherapySessionRow.__table__).order_by(TherapySessionRow.id)
        if patient_id is not None:
            query = query.where(TherapySessionRow.patient_id == patient_id)
        if states is not None:
            query = query.where(TherapySessionRow.state.in_(states))
        if station_only:
            query = query.where(TherapySessionRow.station == self.station)
        try:
            with self._engine.connect() as conn:
                rows = conn.execute(query).all()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, "read the sessions") from None
        return [_session(r._mapping) for r in rows]


def _patient(row: RowMapping) -> PatientRecord:
    return PatientRecord(id=int(row["id"]), code=row["code"], notes=row["notes"],
                         limits=_load(row["limits"], {}), last_exercise=_load(row["last_exercise"], {}),
                         station=row["station"], created=float(row["created"]),
                         updated=float(row["updated"]), reach=_load(row["reach"]))


def _exercise(row: RowMapping) -> ExerciseRecord:
    return ExerciseRecord(id=int(row["id"]), patient_id=int(row["patient_id"]), name=row["name"],
                          description=row["description"], spec=_load(row["spec"], {}),
                          record=_load(row["record"], {}), path=_load(row["path"], []),
                          t_min=float(row["t_min"]), fit_error_mm=float(row["fit_error_mm"]),
                          created=float(row["created"]))


def _session(row: RowMapping) -> SessionRecord:
    return SessionRecord(id=int(row["id"]), patient_id=int(row["patient_id"]),
                         station=row["station"], state=row["state"], started=float(row["started"]),
                         ended=None if row["ended"] is None else float(row["ended"]),
                         limits=_load(row["limits"], {}), recording=row["recording"],
                         rows=int(row["rows"]), lost=int(row["lost"]),
                         metrics=_load(row["metrics"]), summary=_load(row["summary"]),
                         error=row["error"], goal=row["goal"])
