"""supervision (issue 18, item 2): a session started from the dashboard is supervised

* ``sessions.supervised``: the runner pauses the session when no supervising page has been heard for
  ``REHAB_SUPERVISION_TIMEOUT_S``; false for a session an API client started unsupervised (allowed only with
  ``REHAB_ALLOW_UNSUPERVISED``, and recorded in the session log), and for every session before this revision.
* ``sessions.supervision_wall``: the wall time (Unix seconds) of the last heartbeat of a supervising page
  (a float, read as it is by the runner's mailbox on both SQLite and PostgreSQL).

Revision ID: 0006
Revises: 0005
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # plain ADD COLUMN (SQLite supports it with a constant default): a batch operation would rebuild the
    # sessions table, and dropping it would cascade to every session's samples
    op.add_column("sessions", sa.Column("supervised", sa.Boolean(), nullable=False, server_default=sa.false()))
    op.add_column("sessions", sa.Column("supervision_wall", sa.Float(), nullable=True))


def downgrade() -> None:
    # a plain DROP COLUMN (SQLite >= 3.35, PostgreSQL), for the same reason
    op.execute(sa.text("ALTER TABLE sessions DROP COLUMN supervision_wall"))
    op.execute(sa.text("ALTER TABLE sessions DROP COLUMN supervised"))
