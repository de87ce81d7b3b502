"""A patient's reach: patients.reach, the region the hand may go and its top speed.

A JSON value (`server.therapy.reach.Reach`: a start point and six extents in cm, a top hand
speed in cm/s), PostgreSQL's `json` type and TEXT holding the JSON on SQLite like the other JSON
columns (0004). Nullable: the patients stored before keep the joint ranges they have and no
reach (NULL).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-29
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0005"
down_revision: Union[str, Sequence[str], None] = "0004"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    json_type = postgresql.JSON() if op.get_bind().dialect.name == "postgresql" else sa.Text()
    op.add_column("patients", sa.Column("reach", json_type, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("patients") as batch:
        batch.drop_column("reach")
