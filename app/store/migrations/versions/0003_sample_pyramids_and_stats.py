"""sample pyramids and session statistics (sample format 2)

Adds ``sample_envelopes`` (the min / max / mean pyramid of each session's
samples) and ``session_stats`` (running statistics folded chunk by chunk).
Chunks written before keep their version-1 encoding and still read
(``app.store.samples.decode``); their sessions are indexed on first use
(``app.store.crud.ensure_indexed``), so the upgrade itself is instant.

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "sample_envelopes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("level", sa.Integer(), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=False),
        sa.Column("first_index", sa.Integer(), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.Column("t0", sa.Float(), nullable=False),
        sa.Column("t1", sa.Float(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("session_id", "level", "seq", name="uq_envelope_seq"),
    )
    with op.batch_alter_table("sample_envelopes", schema=None) as batch_op:
        batch_op.create_index("ix_envelope_t", ["session_id", "level", "t0"], unique=False)
        batch_op.create_index("ix_envelope_index", ["session_id", "level", "first_index"], unique=False)

    op.create_table(
        "session_stats",
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("chunks", sa.Integer(), nullable=False),
        sa.Column("samples", sa.Integer(), nullable=False),
        sa.Column("last_seq", sa.Integer(), nullable=False),
        sa.Column("t_first", sa.Float(), nullable=True),
        sa.Column("t_last", sa.Float(), nullable=True),
        sa.Column("sample_interval_s", sa.Float(), nullable=True),
        sa.Column("summary_state", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("session_id"),
    )


def downgrade() -> None:
    op.drop_table("session_stats")
    with op.batch_alter_table("sample_envelopes", schema=None) as batch_op:
        batch_op.drop_index("ix_envelope_index")
        batch_op.drop_index("ix_envelope_t")
    op.drop_table("sample_envelopes")
