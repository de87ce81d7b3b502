"""The tables, as SQLAlchemy 2 typed models. Alembic migrations (server/storage/migrations/)
create and change them; these classes describe the newest revision and are what the store
queries. JSON columns are TEXT holding JSON written by `server.storage.events.dump_json`, the
same on SQLite and PostgreSQL.
"""

from __future__ import annotations

from sqlalchemy import Boolean, Float, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


#: one column value as SQLAlchemy takes it in an insert or update
ColumnValue = str | int | float | bool | None
#: column name -> value: what one row's insert or update sets
RowValues = dict[str, ColumnValue]


class Base(DeclarativeBase):
    """Declarative base of every icpg table."""


class EventRow(Base):
    """One accepted command or refusal (table `events`).

    ts: unix time, s; station: which `icpg serve` wrote it (ICPG_STATION); accepted: 1/0;
    status_code: HTTP-style; request/changed/previous/new: JSON text; seq/t: the loop tick and
    loop time (s) at which an accepted command took effect (NULL until known, and for refusals).
    """

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    ts: Mapped[float] = mapped_column(Float, nullable=False)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    kind: Mapped[str] = mapped_column(Text, nullable=False)
    accepted: Mapped[bool] = mapped_column(Boolean, nullable=False)
    status_code: Mapped[int] = mapped_column(Integer, nullable=False)
    client: Mapped[str] = mapped_column(Text, nullable=False)
    message: Mapped[str] = mapped_column(Text, nullable=False)
    request: Mapped[str] = mapped_column(Text, nullable=False)
    changed: Mapped[str] = mapped_column(Text, nullable=False)
    previous: Mapped[str] = mapped_column(Text, nullable=False)
    new: Mapped[str] = mapped_column(Text, nullable=False)
    seq: Mapped[int | None] = mapped_column(Integer, nullable=True)
    t: Mapped[float | None] = mapped_column(Float, nullable=True)

    __table_args__ = (
        Index("events_ts", "ts"),
        Index("events_station_id", "station", "id"),
    )


class RefusalWindow(Base):
    """Unauthenticated refusals counted instead of stored one row each (table
    `refusal_windows`): per station, kind and status code, one row per window of
    `window_s` seconds starting at `window_start` (unix s); `count` refusals happened in it, the
    first `sampled` of them are also rows of `events`."""

    __tablename__ = "refusal_windows"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    kind: Mapped[str] = mapped_column(Text, nullable=False)
    status_code: Mapped[int] = mapped_column(Integer, nullable=False)
    window_start: Mapped[float] = mapped_column(Float, nullable=False)
    window_s: Mapped[float] = mapped_column(Float, nullable=False)
    count: Mapped[int] = mapped_column(Integer, nullable=False)
    sampled: Mapped[int] = mapped_column(Integer, nullable=False)

    __table_args__ = (Index("refusal_windows_start", "window_start"),)


# -- therapy (server.storage.therapy): pseudonymous patients, their saved exercises, sessions ----

class PatientRow(Base):
    """A patient (table `patients`): pseudonymous, a `code` and free `notes`, nothing else
    personal. limits: JSON {"lower", "upper", "max_velocity"} per joint (rad, rad/s, inside the
    robot's); last_exercise: JSON, the exercise parameters last used ({} when none);
    created/updated: unix s; station: which `icpg serve` created it."""

    __tablename__ = "patients"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    code: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    notes: Mapped[str] = mapped_column(Text, nullable=False)
    limits: Mapped[str] = mapped_column(Text, nullable=False)
    last_exercise: Mapped[str] = mapped_column(Text, nullable=False)
    created: Mapped[float] = mapped_column(Float, nullable=False)
    updated: Mapped[float] = mapped_column(Float, nullable=False)


class PatientExerciseRow(Base):
    """An exercise built for a patient (table `patient_exercises`), kept so it can be replayed
    after a restart. name: the motion's name (unique: one motion namespace per service);
    spec: JSON, the form it was built from; record: JSON, the motion-library record
    (`ExerciseBuild.library_record`); path: JSON (M, 3) m, the designed path (preview);
    t_min: s under the patient's limits; fit_error_mm: mm; created: unix s."""

    __tablename__ = "patient_exercises"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    patient_id: Mapped[int] = mapped_column(Integer, ForeignKey("patients.id", ondelete="CASCADE"),
                                            nullable=False)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    name: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    description: Mapped[str] = mapped_column(Text, nullable=False)
    spec: Mapped[str] = mapped_column(Text, nullable=False)
    record: Mapped[str] = mapped_column(Text, nullable=False)
    path: Mapped[str] = mapped_column(Text, nullable=False)
    t_min: Mapped[float] = mapped_column(Float, nullable=False)
    fit_error_mm: Mapped[float] = mapped_column(Float, nullable=False)
    created: Mapped[float] = mapped_column(Float, nullable=False)

    __table_args__ = (Index("patient_exercises_patient", "patient_id"),)


class TherapySessionRow(Base):
    """A therapy session (table `therapy_sessions`). state: running | reporting | reported |
    failed | interrupted; started/ended: unix s; limits: JSON, the patient's limits in force;
    recording: the CSV file's path relative to the therapy data folder; rows/lost: samples
    written / lost to the ring; metrics: JSON (`SessionMetrics.to_dict`), summary: JSON
    (`SessionSummary.to_dict`), both NULL until reported; error: why no report (NULL when none)."""

    __tablename__ = "therapy_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    patient_id: Mapped[int] = mapped_column(Integer, ForeignKey("patients.id", ondelete="CASCADE"),
                                            nullable=False)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    state: Mapped[str] = mapped_column(String(16), nullable=False)
    started: Mapped[float] = mapped_column(Float, nullable=False)
    ended: Mapped[float | None] = mapped_column(Float, nullable=True)
    limits: Mapped[str] = mapped_column(Text, nullable=False)
    recording: Mapped[str] = mapped_column(Text, nullable=False)
    rows: Mapped[int] = mapped_column(Integer, nullable=False)
    lost: Mapped[int] = mapped_column(Integer, nullable=False)
    metrics: Mapped[str | None] = mapped_column(Text, nullable=True)
    summary: Mapped[str | None] = mapped_column(Text, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)

    __table_args__ = (Index("therapy_sessions_patient", "patient_id", "id"),
                      Index("therapy_sessions_state", "state"))
