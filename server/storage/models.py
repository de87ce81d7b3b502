"""The tables, as SQLAlchemy 2 typed models. Alembic migrations (server/storage/migrations/)
create and change them; these classes describe the newest revision and are what the store
queries. JSON columns are TEXT holding JSON written by `server.storage.events.dump_json`, the
same on SQLite and PostgreSQL.
"""

from __future__ import annotations

from sqlalchemy import Boolean, Float, Index, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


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
