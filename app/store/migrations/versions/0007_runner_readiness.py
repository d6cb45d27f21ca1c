"""runner readiness: whether a station's runner processes are ready to run sessions

* ``service_processes.runners``: ``preparing`` while the station's runner forkserver loads (or, after a fresh
  install or an upgrade, compiles) the simulation kernels, then ``ready``, or ``failed``; NULL for a process
  without a station, and for every process of an older version (treated as ready).
* ``service_processes.runners_detail``: why they could not be prepared.

An API process refuses to start a session on a station that is not ready (503 with the reason) instead of
writing a start that would move the leg minutes after the therapist asked.

Revision ID: 0007
Revises: 0006
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("service_processes", sa.Column("runners", sa.String(16), nullable=True))
    op.add_column("service_processes", sa.Column("runners_detail", sa.String(256), nullable=True))


def downgrade() -> None:
    # a plain DROP COLUMN (SQLite >= 3.35, PostgreSQL), as in 0006
    op.execute(sa.text("ALTER TABLE service_processes DROP COLUMN runners_detail"))
    op.execute(sa.text("ALTER TABLE service_processes DROP COLUMN runners"))
