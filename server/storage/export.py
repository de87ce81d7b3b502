"""Every table of the icpg database out as JSON or CSV, and a JSON export back in.

JSON: one object `{"format": "icpg-export", "revision": "<alembic revision>", "exported_at":
<unix s>, "tables": {"<table>": [{column: value, ...}, ...], ...}}`, rows in primary-key order,
the JSON columns (request, limits, metrics, ...) as JSON values, the same from SQLite and PostgreSQL.
CSV: one `<table>.csv` per table in a folder, a header row of column names, a JSON column's
value as its JSON text.

`import_json` adds the rows of an export to a database at the same revision (every table of
the schema, new ids, same order, references remapped): it restores an export, or moves a
station's SQLite database into a clinic's PostgreSQL.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from sqlalchemy import Connection, Engine, MetaData, Table, insert, select

from server.storage import migrate
from server.storage.events import clean_value
from server.storage.models import Base, JsonColumn, dump_json_text

def _tables(conn: Connection) -> MetaData:
    """Every table in the database; those of the schema with the models' column types (so a
    JSON column reads as its values on SQLite too), any other (alembic_version) as reflected."""
    meta = MetaData()
    meta.reflect(conn)
    for table in Base.metadata.sorted_tables:
        if table.name in meta.tables:
            meta.remove(meta.tables[table.name])
            table.to_metadata(meta)
    return meta


def _rows(conn: Connection, table: Table) -> Iterator[dict[str, object]]:
    order = list(table.primary_key.columns) or list(table.columns)
    result = conn.execution_options(stream_results=True, yield_per=1000).execute(
        select(table).order_by(*order))
    for row in result:
        yield dict(row._mapping)


def export_json(engine: Engine, out: IO[str]) -> dict[str, int]:
    """Write the JSON export of every table to `out`; returns {table: rows}."""
    counts: dict[str, int] = {}
    with engine.connect() as conn:
        revision = migrate.current_revision(conn)
        meta = _tables(conn)
        out.write('{"format": "icpg-export", "revision": %s, "exported_at": %s, "tables": {'
                  % (json.dumps(revision), json.dumps(time.time())))
        for t_index, table in enumerate(meta.sorted_tables):
            out.write(("," if t_index else "") + "\n" + json.dumps(table.name) + ": [")
            n = 0
            for row in _rows(conn, table):
                # ASCII: a lone surrogate that older code stored (escaped) stays an escape, as stored
                out.write(("," if n else "") + "\n" + json.dumps(row, default=str))
                n += 1
            out.write("\n]")
            counts[table.name] = n
        out.write("\n}}\n")
    return counts


def _csv_cell(value: object, json_column: bool) -> object:
    """NULL as an empty cell, a JSON column's value as its JSON text."""
    if value is None:
        return ""
    return dump_json_text(clean_value(value)) if json_column else value


def export_csv(engine: Engine, folder: Path) -> dict[str, int]:
    """Write `<table>.csv` for every table into `folder` (created); returns {table: rows}."""
    folder.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    with engine.connect() as conn:
        for table in _tables(conn).sorted_tables:
            with open(folder / f"{table.name}.csv", "w", newline="", encoding="utf-8") as fh:
                writer = csv.writer(fh)
                columns = [c.name for c in table.columns]
                json_columns = {c.name for c in table.columns if isinstance(c.type, JsonColumn)}
                writer.writerow(columns)
                n = 0
                for row in _rows(conn, table):
                    writer.writerow([_csv_cell(row[c], c in json_columns) for c in columns])
                    n += 1
            counts[table.name] = n
    return counts


def import_json(engine: Engine, source: IO[str], *, batch: int = 1000) -> dict[str, int]:
    """Add the rows of a JSON export (same revision as the database) to it, every table of the
    schema in foreign-key order; rows get new ids and references to them follow. Returns
    {table: rows added}. Raises ValueError for a file that is not an export of this revision
    (sqlalchemy's IntegrityError when a row clashes with one already there, e.g. a patient code)."""
    data = json.load(source)
    if not isinstance(data, dict) or data.get("format") != "icpg-export":
        raise ValueError("not an icpg export (no \"format\": \"icpg-export\")")
    head = migrate.head_revision()
    if data.get("revision") != head:
        raise ValueError(f"the export is of schema revision {data.get('revision')!r}, this "
                         f"database is at {head!r}: upgrade the exported database first "
                         f"(`icpg db upgrade`), then export it again")
    tables = data.get("tables") or {}
    ordered = Base.metadata.sorted_tables
    referenced = {fk.column.table.name for table in ordered for fk in table.foreign_keys}
    new_ids: dict[str, dict[object, object]] = {name: {} for name in referenced}
    counts: dict[str, int] = {}
    with engine.begin() as conn:
        for table in ordered:
            columns = {c.name for c in table.columns} - {"id"}
            refs = {fk.parent.name: fk.column.table.name for fk in table.foreign_keys}
            pending: list[tuple[object, dict[str, object]]] = []
            for row in tables.get(table.name, []):
                values = {k: v for k, v in row.items() if k in columns}
                for column, target in refs.items():
                    if values.get(column) is not None:
                        try:
                            values[column] = new_ids[target][values[column]]
                        except KeyError:
                            raise ValueError(f"{table.name} row {row.get('id')} refers to "
                                             f"{target} {values[column]}, which the export "
                                             f"does not hold") from None
                pending.append((row.get("id"), values))
            if table.name in referenced:          # one by one: the new ids are needed
                for old_id, values in pending:
                    new_ids[table.name][old_id] = conn.execute(
                        insert(table).values(**values)).inserted_primary_key[0]
            else:
                for start in range(0, len(pending), batch):
                    conn.execute(insert(table), [v for _, v in pending[start:start + batch]])
            counts[table.name] = len(pending)
    return counts
