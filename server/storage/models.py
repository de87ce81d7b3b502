"""The tables, as SQLAlchemy 2 typed models. Alembic migrations (server/storage/migrations/)
create and change them; these classes describe the newest revision and are what the store
queries. JSON columns (`JsonColumn`) take and give JSON values (dicts, lists, numbers, strings):
PostgreSQL's `json` type, TEXT holding the JSON on SQLite.
"""

from __future__ import annotations

import json

from pydantic import JsonValue
from sqlalchemy import Boolean, Dialect, Float, ForeignKey, Index, Integer, String, Text
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator, TypeEngine


#: one column value as SQLAlchemy takes it in an insert or update
ColumnValue = JsonValue
#: column name -> value: what one row's insert or update sets
RowValues = dict[str, ColumnValue]


def dump_json_text(value: JsonValue) -> str:
    """The JSON text every JSON column stores: compact, UTF-8 as is, no NaN or infinity (a
    non-finite float raises ValueError: `json` would write `NaN`, which is not JSON)."""
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


class JsonColumn(TypeDecorator[JsonValue]):
    """A column of JSON values. PostgreSQL: its `json` type (the database checks the text;
    written by the engine's serializer, `dump_json_text`). SQLite: TEXT holding the JSON, written
    and parsed here; a column declared `JSON` would get NUMERIC affinity there, which turns the
    text `5` into an integer. Python None is JSON `null`, or SQL NULL where `none_as_null` (the
    nullable columns: not reported yet). A stored text that does not parse (an SQLite file edited
    by hand) reads as {"unreadable": "<its first 200 characters>"}, so one bad cell cannot break
    a page."""

    impl = Text
    cache_ok = True

    def __init__(self, none_as_null: bool = False) -> None:
        super().__init__()
        self.none_as_null = none_as_null
        # without this SQLAlchemy writes a Python None as SQL NULL before asking the type
        self.should_evaluate_none = not none_as_null

    def load_dialect_impl(self, dialect: Dialect) -> TypeEngine[JsonValue]:
        if dialect.name == "postgresql":
            return dialect.type_descriptor(postgresql.JSON(none_as_null=self.none_as_null))
        return dialect.type_descriptor(Text())

    def process_bind_param(self, value: JsonValue, dialect: Dialect) -> JsonValue:
        if dialect.name == "postgresql" or (value is None and self.none_as_null):
            return value
        return dump_json_text(value)

    def process_result_value(self, value: JsonValue, dialect: Dialect) -> JsonValue:
        if dialect.name == "postgresql" or not isinstance(value, str):
            return value
        try:
            return json.loads(value)
        except ValueError:
            return {"unreadable": value[:200]}


class Base(DeclarativeBase):
    """Declarative base of every icpg table."""


class EventRow(Base):
    """One accepted command or refusal (table `events`).

    ts: unix time, s; station: which `icpg serve` wrote it (ICPG_STATION); accepted: 1/0;
    status_code: HTTP-style; request/changed/previous/new: JSON values; seq/t: the loop tick and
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
    request: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    changed: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    previous: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    new: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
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
    robot's); reach: JSON, the region the hand may go and its top speed in cm and cm/s
    (`server.therapy.reach.Reach`), NULL for a patient given joint ranges only; last_exercise:
    JSON, the exercise parameters last used ({} when none); created/updated: unix s; station:
    which `icpg serve` created it."""

    __tablename__ = "patients"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    code: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    notes: Mapped[str] = mapped_column(Text, nullable=False)
    limits: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    last_exercise: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    created: Mapped[float] = mapped_column(Float, nullable=False)
    updated: Mapped[float] = mapped_column(Float, nullable=False)
    reach: Mapped[JsonValue] = mapped_column(JsonColumn(none_as_null=True), nullable=True)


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
    spec: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    record: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    path: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    t_min: Mapped[float] = mapped_column(Float, nullable=False)
    fit_error_mm: Mapped[float] = mapped_column(Float, nullable=False)
    created: Mapped[float] = mapped_column(Float, nullable=False)

    __table_args__ = (Index("patient_exercises_patient", "patient_id"),)


class TherapySessionRow(Base):
    """A therapy session (table `therapy_sessions`). state: running | reporting | reported |
    failed | interrupted; started/ended: unix s; limits: JSON, the patient's limits in force;
    recording: the CSV file's path relative to the therapy data folder; rows/lost: samples
    written / lost to the ring; metrics: JSON (`SessionMetrics.to_dict`), summary: JSON
    (`SessionSummary.to_dict`), both NULL until reported; error: why no report (NULL when none);
    goal: what the session aims at, one line of the therapist's (NULL when none; migration 0006)."""

    __tablename__ = "therapy_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    patient_id: Mapped[int] = mapped_column(Integer, ForeignKey("patients.id", ondelete="CASCADE"),
                                            nullable=False)
    station: Mapped[str] = mapped_column(String(128), nullable=False)
    state: Mapped[str] = mapped_column(String(16), nullable=False)
    started: Mapped[float] = mapped_column(Float, nullable=False)
    ended: Mapped[float | None] = mapped_column(Float, nullable=True)
    limits: Mapped[JsonValue] = mapped_column(JsonColumn, nullable=False)
    recording: Mapped[str] = mapped_column(Text, nullable=False)
    rows: Mapped[int] = mapped_column(Integer, nullable=False)
    lost: Mapped[int] = mapped_column(Integer, nullable=False)
    metrics: Mapped[JsonValue] = mapped_column(JsonColumn(none_as_null=True), nullable=True)
    summary: Mapped[JsonValue] = mapped_column(JsonColumn(none_as_null=True), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    goal: Mapped[str | None] = mapped_column(Text, nullable=True)

    __table_args__ = (Index("therapy_sessions_patient", "patient_id", "id"),
                      Index("therapy_sessions_state", "state"))
