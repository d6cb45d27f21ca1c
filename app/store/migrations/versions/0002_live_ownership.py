"""live sessions owned by a station: leases, the process registry, commands and the live outbox

Revision ID: 0002
Revises: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

LIVE = "state IN ('running', 'paused')"


def upgrade() -> None:
    # A live session left by a service of the previous version has no lease and no runner that could renew one:
    # it is interrupted here (its samples are kept), before one-live-session-per-patient is enforced.
    op.execute(
        sa.text(
            f"UPDATE sessions SET state = 'interrupted', "
            f"end_reason = 'interrupted by the store upgrade: the service was not running it' "
            f"WHERE {LIVE}"
        )
    )
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("station", sa.String(length=128), nullable=True))
        batch_op.add_column(sa.Column("lease_expires_at", sa.DateTime(), nullable=True))
        batch_op.add_column(sa.Column("runner_pid", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("live", sa.JSON(), nullable=True))
        batch_op.create_index(batch_op.f("ix_sessions_station"), ["station"], unique=False)
        batch_op.create_index(
            "uq_live_session_per_patient",
            ["patient_id"],
            unique=True,
            sqlite_where=sa.text(LIVE),
            postgresql_where=sa.text(LIVE),
        )

    op.create_table(
        "service_processes",
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("roles", sa.String(length=32), nullable=False),
        sa.Column("host", sa.String(length=256), nullable=False),
        sa.Column("pid", sa.Integer(), nullable=False),
        sa.Column("started_at", sa.DateTime(), nullable=False),
        sa.Column("heartbeat_at", sa.DateTime(), nullable=False),
        sa.Column("version", sa.String(length=32), nullable=False),
        sa.PrimaryKeyConstraint("name"),
    )
    op.create_table(
        "session_commands",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("station", sa.String(length=128), nullable=True),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("args", sa.JSON(), nullable=True),
        sa.Column("user_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("wall", sa.Float(), nullable=False),
        sa.Column("taken_at", sa.DateTime(), nullable=True),
        sa.Column("result", sa.JSON(), nullable=True),
        sa.Column("token", sa.String(length=32), nullable=True),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("session_commands", schema=None) as batch_op:
        batch_op.create_index("ix_command_session", ["session_id", "id"], unique=False)
        batch_op.create_index("ix_command_station_open", ["station", "taken_at"], unique=False)
        batch_op.create_index("ix_command_token", ["session_id", "token"], unique=False)
    op.create_table(
        "live_outbox",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("wall", sa.Float(), nullable=False),
        sa.Column("payload", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("id"),
    )


def downgrade() -> None:
    op.drop_table("live_outbox")
    with op.batch_alter_table("session_commands", schema=None) as batch_op:
        batch_op.drop_index("ix_command_token")
        batch_op.drop_index("ix_command_station_open")
        batch_op.drop_index("ix_command_session")
    op.drop_table("session_commands")
    op.drop_table("service_processes")
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.drop_index("uq_live_session_per_patient")
        batch_op.drop_index(batch_op.f("ix_sessions_station"))
        batch_op.drop_column("live")
        batch_op.drop_column("runner_pid")
        batch_op.drop_column("lease_expires_at")
        batch_op.drop_column("station")
