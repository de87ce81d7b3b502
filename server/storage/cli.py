"""`icpg db`: the history database from the command line.

    icpg db status                      where the database is, its schema revision, rows
    icpg db upgrade                     migrate to the newest schema (a SQLite file is backed up first)
    icpg db export [-f json|csv] [-o OUT]   every table: JSON to OUT (default stdout), CSV into folder OUT
    icpg db import FILE.json            add the rows of an export (restore, or SQLite -> PostgreSQL)
    icpg db backup OUT.sqlite3          online copy of a SQLite file (safe while a server runs)

The database is the one `icpg serve` would use: --database-url / ICPG_DATABASE_URL, else
--history / ICPG_HISTORY_PATH, else history.sqlite3 in the user's data folder. `upgrade` and
`import` take the one-server-per-file lock of a SQLite file, so they refuse to run beside a
server; `status`, `export` and `backup` only read and work while it runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sqlalchemy import Engine, func, select
from sqlalchemy.exc import SQLAlchemyError

from server.storage import export as export_mod
from server.storage import migrate
from server.storage.lock import FileLock, LockedError
from server.storage.models import EventRow
from server.storage.database import (StorageError, database_target, options_from_settings,
                                     server_engine, sqlite_engine, where_of)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="icpg db", description="The history database: status, "
                                     "schema upgrade, export/import, backup.")
    parser.add_argument("--database-url", default=None, help="SQLAlchemy URL of a database server "
                        "(env ICPG_DATABASE_URL), e.g. postgresql+psycopg://icpg@db/icpg")
    parser.add_argument("--history", default=None, metavar="PATH",
                        help="SQLite file (env ICPG_HISTORY_PATH); default: the user's data folder")
    parser.add_argument("--station", default=None, help="station name given to rows of a "
                        "pre-Alembic file on upgrade (env ICPG_STATION; default: host name)")
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("status", help="where the database is, its revision, row counts")
    sub.add_parser("upgrade", help="migrate to the newest schema (SQLite: backup first)")
    exp = sub.add_parser("export", help="every table as JSON (one file) or CSV (one per table)")
    exp.add_argument("-f", "--format", choices=("json", "csv"), default="json")
    exp.add_argument("-o", "--output", default=None,
                     help="JSON: file (default stdout); CSV: folder (required)")
    imp = sub.add_parser("import", help="add the rows of a JSON export to this database")
    imp.add_argument("file", help="a file written by `icpg db export -f json`")
    bak = sub.add_parser("backup", help="online copy of the SQLite file")
    bak.add_argument("output", help="the copy's path (must not exist)")
    return parser


def _settings(args: argparse.Namespace):  # noqa: ANN202 - server.config.Settings
    from server.config import Settings

    overrides = {"console": False}
    if args.database_url:
        overrides["database_url"] = args.database_url
    if args.history:
        overrides["history_path"] = args.history
    if args.station:
        overrides["station"] = args.station
    return Settings(**overrides)


def _engine(settings) -> tuple[Engine, Path | None, str]:  # noqa: ANN001
    url, path = database_target(settings)
    options = options_from_settings(settings)
    if path is not None:
        if not path.exists():
            raise StorageError(f"no history file at {path} (start `icpg serve` once, or give "
                               f"--history / --database-url)")
        return sqlite_engine(path, options.timeout_s), path, where_of(url, path)
    return server_engine(url, options), None, where_of(url, None)


def main(argv: list[str] | None = None) -> int:
    """Run `icpg db ...`; returns the exit status (1 with one line on stderr when it fails)."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        settings = _settings(args)
        engine, path, where = _engine(settings)
    except StorageError as exc:
        print(f"icpg db: {exc}", file=sys.stderr)
        return 1
    lock = None
    try:
        if args.action in ("upgrade", "import") and path is not None:
            lock = FileLock(path)
        return _run(args, engine, path, where, options_from_settings(settings).station)
    except LockedError as exc:
        print(f"icpg db: {exc}", file=sys.stderr)
        return 1
    except (StorageError, SQLAlchemyError, OSError, ValueError) as exc:
        text = " ".join(str(getattr(exc, "orig", None) or exc).split())[:300]
        print(f"icpg db {args.action}: {where}: {text}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
        if lock is not None:
            lock.release()


def _run(args: argparse.Namespace, engine: Engine, path: Path | None, where: str,
         station: str) -> int:
    if args.action == "status":
        with engine.connect() as conn:
            revision = migrate.current_revision(conn)
            rows = conn.execute(select(func.count()).select_from(EventRow)).scalar_one() \
                if revision not in (None, "legacy") else None
        head = migrate.head_revision()
        state = "up to date" if revision == head else f"needs `icpg db upgrade` to {head}"
        print(f"database: {where}\nrevision: {revision} ({state})")
        if rows is not None:
            print(f"events: {rows}")
        return 0
    if args.action == "upgrade":
        result = migrate.upgrade(engine, station=station, sqlite_path=path)
        if result.changed:
            print(f"{where}: upgraded {result.before} -> {result.after}"
                  + (f"; backup of the file before: {result.backup}" if result.backup else ""))
        else:
            print(f"{where}: already at revision {result.after}")
        return 0
    if args.action == "export":
        if args.format == "csv":
            if not args.output:
                print("icpg db export: -f csv needs -o FOLDER", file=sys.stderr)
                return 2
            counts = export_mod.export_csv(engine, Path(args.output))
        elif args.output:
            with open(args.output, "w", encoding="utf-8") as out:
                counts = export_mod.export_json(engine, out)
        else:
            counts = export_mod.export_json(engine, sys.stdout)
        summary = ", ".join(f"{name} {n}" for name, n in counts.items())
        print(f"exported {where}: {summary}", file=sys.stderr)
        return 0
    if args.action == "import":
        migrate.upgrade(engine, station=station, sqlite_path=path)
        with open(args.file, encoding="utf-8") as source:
            counts = export_mod.import_json(engine, source)
        print(f"imported into {where}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
        return 0
    if args.action == "backup":
        if path is None:
            print("icpg db backup: only for a SQLite file; for PostgreSQL use pg_dump "
                  "(see docs/storage.md)", file=sys.stderr)
            return 2
        target = Path(args.output)
        if target.exists():
            print(f"icpg db backup: {target} exists; give a new file", file=sys.stderr)
            return 2
        migrate.copy_sqlite(path, target)
        print(f"backup of {where} written to {target}")
        return 0
    raise AssertionError(args.action)
