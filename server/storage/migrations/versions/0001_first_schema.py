"""The first schema: the `events` table exactly as the pre-Alembic server/history.py made it.

A database made by that code has this table and no `alembic_version`; `server.storage.migrate`
stamps it 0001 and upgrades it from here, so none of its rows is rewritten or lost.

Revision ID: 0001
Revises:
Create Date: 2026-12-16
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: Union[str, Sequence[str], None] = None
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    op.create_table(
        "events",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("ts", sa.Float, nullable=False),            # unix time, s
        sa.Column("kind", sa.Text, nullable=False),
        sa.Column("accepted", sa.Boolean, nullable=False),
        sa.Column("status_code", sa.Integer, nullable=False),
        sa.Column("client", sa.Text, nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("request", sa.Text, nullable=False),       # JSON
        sa.Column("changed", sa.Text, nullable=False),       # JSON list
        sa.Column("previous", sa.Text, nullable=False),      # JSON
        sa.Column("new", sa.Text, nullable=False),           # JSON
        sqlite_autoincrement=True,
    )
    op.create_index("events_ts", "events", ["ts"])


def downgrade() -> None:
    op.drop_index("events_ts", table_name="events")
    op.drop_table("events")
