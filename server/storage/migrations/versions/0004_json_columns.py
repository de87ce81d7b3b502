"""JSON columns: PostgreSQL's `json` type for every column that holds JSON.

events.request/changed/previous/new, patients.limits/last_exercise,
patient_exercises.spec/record/path and therapy_sessions.limits/metrics/summary held JSON as TEXT;
on PostgreSQL they become `json` (the database checks every value; each stored text was written
by `json.dumps`, so `USING column::json` converts it unchanged). On SQLite nothing changes: it has
no JSON storage type, and a column declared JSON would get NUMERIC affinity, which stores the
text `5` as an integer; the TEXT columns keep the JSON text as written (see
`server.storage.models.JsonColumn`).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-22
"""
from typing import Sequence, Union

from alembic import op
from sqlalchemy import Text
from sqlalchemy.dialects import postgresql

revision: str = "0004"
down_revision: Union[str, Sequence[str], None] = "0003"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

#: table -> its JSON columns (nullable ones keep NULL as NULL)
JSON_COLUMNS = {
    "events": ("request", "changed", "previous", "new"),
    "patients": ("limits", "last_exercise"),
    "patient_exercises": ("spec", "record", "path"),
    "therapy_sessions": ("limits", "metrics", "summary"),
}


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, columns in JSON_COLUMNS.items():
        for column in columns:
            op.alter_column(table, column, type_=postgresql.JSON(), existing_type=Text(),
                            postgresql_using=f"\"{column}\"::json")


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, columns in JSON_COLUMNS.items():
        for column in columns:
            op.alter_column(table, column, type_=Text(), existing_type=postgresql.JSON(),
                            postgresql_using=f"\"{column}\"::text")
