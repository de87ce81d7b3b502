"""Therapy: pseudonymous patients, the exercises built for them, therapy sessions.

- patients: a code and free notes (nothing else personal), the patient's joint limits and the
  exercise parameters last used (JSON text), the station that created it;
- patient_exercises: exercises designed live for a patient, kept to be replayed after a restart;
- therapy_sessions: one row per session: state, times, the limits in force, the recording file,
  the report's measures (JSON text) once generated.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: Union[str, Sequence[str], None] = "0002"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    op.create_table(
        "patients",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("station", sa.String(128), nullable=False),
        sa.Column("code", sa.String(64), nullable=False, unique=True),
        sa.Column("notes", sa.Text, nullable=False),
        sa.Column("limits", sa.Text, nullable=False),           # JSON, rad and rad/s
        sa.Column("last_exercise", sa.Text, nullable=False),    # JSON
        sa.Column("created", sa.Float, nullable=False),         # unix s
        sa.Column("updated", sa.Float, nullable=False),
    )
    op.create_table(
        "patient_exercises",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("patient_id", sa.Integer, sa.ForeignKey("patients.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("station", sa.String(128), nullable=False),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("description", sa.Text, nullable=False),
        sa.Column("spec", sa.Text, nullable=False),             # JSON
        sa.Column("record", sa.Text, nullable=False),           # JSON, a motion-library record
        sa.Column("path", sa.Text, nullable=False),             # JSON, (M, 3) m
        sa.Column("t_min", sa.Float, nullable=False),           # s
        sa.Column("fit_error_mm", sa.Float, nullable=False),
        sa.Column("created", sa.Float, nullable=False),
    )
    op.create_index("patient_exercises_patient", "patient_exercises", ["patient_id"])
    op.create_table(
        "therapy_sessions",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("patient_id", sa.Integer, sa.ForeignKey("patients.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("station", sa.String(128), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("started", sa.Float, nullable=False),         # unix s
        sa.Column("ended", sa.Float, nullable=True),
        sa.Column("limits", sa.Text, nullable=False),           # JSON
        sa.Column("recording", sa.Text, nullable=False),        # path in the data folder
        sa.Column("rows", sa.Integer, nullable=False),
        sa.Column("lost", sa.Integer, nullable=False),
        sa.Column("metrics", sa.Text, nullable=True),           # JSON
        sa.Column("summary", sa.Text, nullable=True),           # JSON
        sa.Column("error", sa.Text, nullable=True),
    )
    op.create_index("therapy_sessions_patient", "therapy_sessions", ["patient_id", "id"])
    op.create_index("therapy_sessions_state", "therapy_sessions", ["state"])


def downgrade() -> None:
    op.drop_index("therapy_sessions_state", table_name="therapy_sessions")
    op.drop_index("therapy_sessions_patient", table_name="therapy_sessions")
    op.drop_table("therapy_sessions")
    op.drop_index("patient_exercises_patient", table_name="patient_exercises")
    op.drop_table("patient_exercises")
    op.drop_table("patients")
