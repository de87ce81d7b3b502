"""Schema upgrades with Alembic, run at start (`History.from_settings`) and by `icpg db upgrade`.

- A database without `alembic_version` but with an `events` table was written by the
  pre-Alembic server/history.py: it is stamped revision 0001 (its schema) and upgraded from there.
- A SQLite file that needs an upgrade is first copied (SQLite's online backup) next to itself as
  `<name>.before-<revision>-<UTC time>.sqlite3`; the copy is what to restore if an upgrade fails.
- On PostgreSQL the upgrade holds an advisory lock, so stations starting together upgrade once.
"""

from __future__ import annotations

import datetime as _dt
import logging
import sqlite3
import threading
from dataclasses import dataclass
from pathlib import Path

# Alembic names its plugins (on import) and says "Context impl SQLiteImpl" at INFO on every
# start; keep the service log to what changed (the store logs an upgrade itself)
if logging.getLogger("alembic").level == logging.NOTSET:
    logging.getLogger("alembic").setLevel(logging.WARNING)

from alembic import command  # noqa: E402
from alembic.config import Config  # noqa: E402
from alembic.runtime.migration import MigrationContext  # noqa: E402
from alembic.script import ScriptDirectory  # noqa: E402
from sqlalchemy import Connection, Engine, inspect, text  # noqa: E402

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
#: the revision of the pre-Alembic schema
LEGACY_REVISION = "0001"
#: pg_advisory_lock key held while upgrading a PostgreSQL database ("icpg" in ASCII)
PG_UPGRADE_LOCK = 0x69637067
#: Alembic's `context` is process-global: one migration at a time in this process
_ALEMBIC = threading.Lock()


@dataclass(frozen=True)
class UpgradeResult:
    """What `upgrade` did: the revision before (None: empty database; "legacy" when it was
    stamped), the revision after, and the SQLite backup made first (None when none was needed)."""

    before: str | None
    after: str
    backup: Path | None

    @property
    def changed(self) -> bool:
        return self.before != self.after


def alembic_config(connection: Connection | None = None, *, station: str = "unknown") -> Config:
    """An Alembic Config for the shipped migrations; `connection` is the one they run on."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["station"] = station
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


class NewerSchemaError(ValueError):
    """The database was migrated by a newer icpg than this one."""


def known_revisions() -> set[str]:
    """Every revision the shipped migrations know."""
    return {rev.revision for rev in ScriptDirectory.from_config(alembic_config()).walk_revisions()}


def head_revision() -> str:
    """The newest revision the shipped migrations know."""
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None
    return head


def current_revision(connection: Connection) -> str | None:
    """The database's revision: None for an empty database, "legacy" for a pre-Alembic one."""
    revision = MigrationContext.configure(connection).get_current_revision()
    if revision is None and inspect(connection).has_table("events"):
        return "legacy"
    return revision


def sqlite_backup(path: Path, label: str) -> Path:
    """Copy the SQLite file at `path` (consistent, while others may read it) to
    `<stem>.before-<label>-<UTC time>.sqlite3` in the same folder; returns the copy's path."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    target = path.with_name(f"{path.stem}.before-{label}-{stamp}.sqlite3")
    copy_sqlite(path, target)
    return target


def copy_sqlite(path: Path, target: Path) -> None:
    """A consistent copy of the SQLite file at `path` in `target` (SQLite's online backup: safe
    while a server writes it)."""
    source = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        dest = sqlite3.connect(target)
        try:
            source.backup(dest)
        finally:
            dest.close()
    finally:
        source.close()


def upgrade(engine: Engine, *, station: str, sqlite_path: Path | None = None) -> UpgradeResult:
    """Bring the database behind `engine` to the newest revision (see the module docstring).

    Raises sqlalchemy / OSError exceptions as they come; the caller names the database."""
    head = head_revision()
    with engine.connect() as conn:
        before = current_revision(conn)
    if before == head:
        return UpgradeResult(before, head, None)
    if before not in (None, "legacy") and before not in known_revisions():
        raise NewerSchemaError(f"the database is at schema revision {before!r}, which this icpg "
                               f"does not know (its newest is {head!r}): run a newer icpg")
    backup = None
    if sqlite_path is not None and before is not None:
        backup = sqlite_backup(sqlite_path, "legacy" if before == "legacy" else before)
    with _ALEMBIC, engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": PG_UPGRADE_LOCK})
            before = current_revision(conn)        # another station may have upgraded meanwhile
            if before == head:
                return UpgradeResult(before, head, None)
        cfg = alembic_config(conn, station=station)
        if before == "legacy":
            command.stamp(cfg, LEGACY_REVISION)
        command.upgrade(cfg, "head")
    return UpgradeResult(before, head, backup)
