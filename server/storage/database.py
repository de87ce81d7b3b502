"""Where the history lives and how it is connected to: the database the settings name (a SQLite
file or a server URL), how messages name it, and engines whose every wait is bounded.

`StorageError` is the one exception of the data layer: a message of one line naming the database
(file path or URL without password) and the reason.
"""

from __future__ import annotations

import math
import os
import socket
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.pool import ConnectionPoolEntry

from server.storage.events import clean_text
from server.storage.models import dump_json_text


class StorageError(Exception):
    """The history cannot be opened or written. The message is one line naming the database
    (file path or URL without password) and the reason."""


def default_sqlite_path() -> Path:
    """The SQLite file used when neither ICPG_DATABASE_URL nor ICPG_HISTORY_PATH is set:
    `history.sqlite3` in the user's data folder (platformdirs; on Linux $XDG_DATA_HOME/icpg,
    by default ~/.local/share/icpg)."""
    import platformdirs

    return Path(platformdirs.user_data_path("icpg", appauthor=False)) / "history.sqlite3"


def default_station() -> str:
    """This machine's host name (the station name when ICPG_STATION is not set)."""
    return socket.gethostname() or "station"


@dataclass(frozen=True)
class StoreOptions:
    """How a store behaves: station name, bounded waits (s), retention (days, rows; 0 = off)."""

    station: str
    timeout_s: float = 5.0
    retention_days: float = 365.0
    retention_rows: int = 0


def short_error(exc: BaseException) -> str:
    """One line for an exception from the driver (without SQLAlchemy's SQL and links)."""
    orig = getattr(exc, "orig", None) or exc
    text = " ".join(str(orig).split())
    return text[:300] or type(orig).__name__


def options_from_settings(settings: object) -> StoreOptions:
    """The StoreOptions the settings give (a `server.config.Settings`, or any object with some of
    its storage attributes: a missing one takes its default; station defaults to the host name)."""
    return StoreOptions(
        station=clean_text(getattr(settings, "station", None) or default_station(), 128),
        timeout_s=float(getattr(settings, "storage_timeout_s", 5.0)),
        retention_days=float(getattr(settings, "history_retention_days", 365.0)),
        retention_rows=int(getattr(settings, "history_retention_rows", 0)))


def database_target(settings: object) -> tuple[URL, Path | None]:
    """(URL, SQLite path or None) of the database the settings name: ICPG_DATABASE_URL, else the
    SQLite file ICPG_HISTORY_PATH, else `default_sqlite_path()`. Raises StorageError for a URL
    that does not parse."""
    url = getattr(settings, "database_url", None)
    if url:
        return parse_url(url)
    return _sqlite_target(Path(getattr(settings, "history_path", None) or default_sqlite_path()))


def parse_url(url: str | URL) -> tuple[URL, Path | None]:
    """(URL, SQLite path or None) for a SQLAlchemy URL; a sqlite:///FILE URL gives its file."""
    try:
        parsed = make_url(url)
    except Exception as exc:  # noqa: BLE001 - any parse problem is the user's URL
        raise StorageError(f"ICPG_DATABASE_URL is not a database URL: {exc}") from None
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        return _sqlite_target(Path(parsed.database))
    return parsed, None


def _sqlite_target(path: Path) -> tuple[URL, Path]:
    path = Path(os.path.abspath(os.path.expanduser(path)))
    return URL.create("sqlite+pysqlite", database=str(path)), path


def where_of(url: URL, path: Path | None) -> str:
    """How messages name the database: the file path, or the URL without its password."""
    return str(path) if path is not None else url.render_as_string(hide_password=True)


def sqlite_engine(path: Path, timeout_s: float) -> Engine:
    """An engine for the SQLite file at `path`: WAL, synchronous=FULL, foreign keys on, busy
    timeout `timeout_s` s (also the pool's wait for a free connection)."""
    engine = create_engine(URL.create("sqlite+pysqlite", database=str(path)),
                           connect_args={"timeout": timeout_s, "check_same_thread": False},
                           pool_timeout=timeout_s)

    @event.listens_for(engine, "connect")
    def _pragmas(dbapi_conn: DBAPIConnection, _record: ConnectionPoolEntry) -> None:
        cur = dbapi_conn.cursor()
        try:
            cur.execute(f"PRAGMA busy_timeout = {int(timeout_s * 1000)}")
            cur.execute("PRAGMA foreign_keys = ON")
            try:
                cur.execute("PRAGMA journal_mode = WAL")
            except Exception:  # noqa: BLE001 - a read-only file keeps its mode; writes report it
                pass
            cur.execute("PRAGMA synchronous = FULL")
        finally:
            cur.close()

    return engine


def server_engine(url: URL, options: StoreOptions) -> Engine:
    """An engine for a database server (PostgreSQL): every wait bounded by options.timeout_s,
    connections checked before use (a restarted server is reconnected to)."""
    timeout_ms = int(options.timeout_s * 1000)
    connect_args: dict[str, str | int] = {}
    if url.get_backend_name() == "postgresql":
        connect_args = {
            "connect_timeout": max(2, math.ceil(options.timeout_s)),
            "options": f"-c statement_timeout={timeout_ms} -c lock_timeout={timeout_ms} "
                       f"-c idle_in_transaction_session_timeout={max(timeout_ms, 60000)}",
            "tcp_user_timeout": timeout_ms,
            "application_name": f"icpg {options.station}"[:63],
        }
    # the JSON columns' text (models.JsonColumn): compact, and a NaN refused instead of written
    return create_engine(url, connect_args=connect_args, pool_pre_ping=True,
                         pool_timeout=options.timeout_s, json_serializer=dump_json_text)
