"""login throttle in the store: failed logins counted by every API process on it

``login_throttle``: one row per username (``user:<name>``) or client address (``ip:<address>``) with the
wall times of its failures within the window, its lock-out and its back-off (``app.api.throttle``). Each API
process kept these in its own memory before, so N processes on one store (``--workers N``, several
``rehab serve``) allowed N times the limits.

Revision ID: 0008
Revises: 0007
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "login_throttle",
        sa.Column("key", sa.String(128), primary_key=True),
        sa.Column("failures", sa.JSON(), nullable=False),
        sa.Column("locked_until", sa.Float(), nullable=False),
        sa.Column("lockouts", sa.Integer(), nullable=False),
        sa.Column("last", sa.Float(), nullable=False),
    )
    op.create_index("ix_login_throttle_last", "login_throttle", ["last"])


def downgrade() -> None:
    op.drop_index("ix_login_throttle_last", table_name="login_throttle")
    op.drop_table("login_throttle")
