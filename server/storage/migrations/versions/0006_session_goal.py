"""A session's goal: therapy_sessions.goal, what the session aims at in the therapist's words.

Free text on one line (at most `server.therapy.goal.MAX_GOAL_CHARS` characters, cleaned of
control characters before it is stored), TEXT on SQLite and PostgreSQL. Nullable: the sessions
stored before have no goal (NULL), and a session may be started without one.

Revision ID: 0006
Revises: 0005
Create Date: 2027-01-05
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: Union[str, Sequence[str], None] = "0005"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    op.add_column("therapy_sessions", sa.Column("goal", sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("therapy_sessions") as batch:
        batch.drop_column("goal")
