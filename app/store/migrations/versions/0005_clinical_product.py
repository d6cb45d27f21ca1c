"""the therapist's product (issue 18): versioned prescriptions, protocols, treated joint, session notes

* Every stored prescription gets ``"spec_version": 1`` in its spec: the meaning it was accepted with (the
  hold inside the cycle period, the warm-up cycles counted among the repetitions). A new prescription is
  version 2 unless it says otherwise (app/live/plan.py, docs/prescriptions.md). The derived plan of a
  stored prescription is not touched: rebuilt from its version-1 spec it is the same.
* ``protocols``: a patient's saved prescriptions with an optional progression; ``prescriptions.protocol_id``
  says which protocol a prescription was made from (no foreign key: on SQLite adding one would rebuild the
  table, and protocols are never deleted).
* ``patients.treated_joint``; ``session_notes`` (therapist and comments of the clinical record).

Revision ID: 0005
Revises: 0004
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

PRESCRIPTIONS = sa.table("prescriptions", sa.column("id", sa.Integer()), sa.column("spec", sa.JSON()))


def _specs(conn: sa.engine.Connection) -> list[tuple[int, dict]]:
    out = []
    for pid, spec in conn.execute(sa.select(PRESCRIPTIONS.c.id, PRESCRIPTIONS.c.spec)).all():
        if isinstance(spec, str):  # a driver that hands JSON back as text
            spec = json.loads(spec)
        out.append((pid, spec if isinstance(spec, dict) else {}))
    return out


def upgrade() -> None:
    conn = op.get_bind()
    for pid, spec in _specs(conn):
        if "spec_version" not in spec:
            conn.execute(
                PRESCRIPTIONS.update().where(PRESCRIPTIONS.c.id == pid).values(spec={**spec, "spec_version": 1})
            )
    op.create_table(
        "protocols",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=120), nullable=False),
        sa.Column("spec", sa.JSON(), nullable=False),
        sa.Column("progression_deg", sa.Float(), nullable=False),
        sa.Column("progression_end", sa.String(length=16), nullable=False),
        sa.Column("archived", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("created_by", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["created_by"], ["users.id"], ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id"),
    )
    op.create_index("ix_protocols_patient_id", "protocols", ["patient_id"], unique=False)
    op.add_column("prescriptions", sa.Column("protocol_id", sa.Integer(), nullable=True))
    op.create_index("ix_prescriptions_protocol_id", "prescriptions", ["protocol_id"], unique=False)
    op.add_column("patients", sa.Column("treated_joint", sa.String(length=8), nullable=True))
    op.create_table(
        "session_notes",
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("therapist", sa.String(length=120), nullable=False),
        sa.Column("comments", sa.Text(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.Column("updated_by", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["updated_by"], ["users.id"], ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("session_id"),
    )


def downgrade() -> None:
    conn = op.get_bind()
    specs = _specs(conn)
    newer = [pid for pid, spec in specs if spec.get("spec_version", 1) != 1]
    if newer:
        raise RuntimeError(
            f"cannot downgrade below 0005: {len(newer)} prescriptions (e.g. {newer[0]}) use "
            "prescription version 2, which the older release would read with another meaning"
        )
    for pid, spec in specs:
        if "spec_version" in spec:
            conn.execute(
                PRESCRIPTIONS.update()
                .where(PRESCRIPTIONS.c.id == pid)
                .values(spec={k: v for k, v in spec.items() if k != "spec_version"})
            )
    op.drop_table("session_notes")
    op.drop_index("ix_prescriptions_protocol_id", table_name="prescriptions")
    # a plain DROP COLUMN (SQLite >= 3.35): a batch rebuild of these tables would, with foreign keys on,
    # cascade the drop of the old table to every session
    op.execute(sa.text("ALTER TABLE patients DROP COLUMN treated_joint"))
    op.execute(sa.text("ALTER TABLE prescriptions DROP COLUMN protocol_id"))
    op.drop_index("ix_protocols_patient_id", table_name="protocols")
    op.drop_table("protocols")
