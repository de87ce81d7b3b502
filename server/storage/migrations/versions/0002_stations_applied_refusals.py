"""Stations, when a command took effect, counted refusals.

- events.station: which `icpg serve` wrote the row (several stations can share one PostgreSQL);
  rows that existed before get the station that runs this upgrade (the file was its own);
- events.seq, events.t: the loop tick and loop time (s) at which an accepted command took
  effect (NULL when unknown);
- refusal_windows: unauthenticated refusals counted per window instead of one row each.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import context, op

revision: str = "0002"
down_revision: Union[str, Sequence[str], None] = "0001"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    station = str(context.config.attributes.get("station") or "unknown")
    with op.batch_alter_table("events") as batch:
        batch.add_column(sa.Column("station", sa.String(128), nullable=False, server_default=""))
        batch.add_column(sa.Column("seq", sa.Integer, nullable=True))
        batch.add_column(sa.Column("t", sa.Float, nullable=True))
    op.execute(sa.text("UPDATE events SET station = :station WHERE station = ''")
               .bindparams(station=station))
    op.create_index("events_station_id", "events", ["station", "id"])
    op.create_table(
        "refusal_windows",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("station", sa.String(128), nullable=False),
        sa.Column("kind", sa.Text, nullable=False),
        sa.Column("status_code", sa.Integer, nullable=False),
        sa.Column("window_start", sa.Float, nullable=False),   # unix s
        sa.Column("window_s", sa.Float, nullable=False),
        sa.Column("count", sa.Integer, nullable=False),
        sa.Column("sampled", sa.Integer, nullable=False),
    )
    op.create_index("refusal_windows_start", "refusal_windows", ["window_start"])


def downgrade() -> None:
    op.drop_index("refusal_windows_start", table_name="refusal_windows")
    op.drop_table("refusal_windows")
    op.drop_index("events_station_id", table_name="events")
    with op.batch_alter_table("events") as batch:
        batch.drop_column("t")
        batch.drop_column("seq")
        batch.drop_column("station")
