"""physics of detections (metric size, speed, verdict), track motion and hints, templates

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import app.db.base

revision = "0014"
down_revision = "0013"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("detections", schema=None) as batch_op:
        batch_op.add_column(sa.Column("plausibility", sa.String(length=16), nullable=True))
        batch_op.add_column(sa.Column("physics", sa.JSON(), nullable=True))
        batch_op.create_index(
            batch_op.f("ix_detections_plausibility"), ["plausibility"], unique=False
        )

    with op.batch_alter_table("tracks", schema=None) as batch_op:
        batch_op.add_column(sa.Column("motion", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("hint", sa.String(length=32), nullable=True))
        batch_op.add_column(
            sa.Column("hint_since", app.db.base.UTCDateTime(timezone=True), nullable=True)
        )

    with op.batch_alter_table("mines", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column(
                "suspected_excavator_alarms",
                sa.Boolean(),
                server_default=sa.false(),
                nullable=False,
            )
        )

    op.create_table(
        "equipment_templates",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("cls", sa.String(length=40), nullable=False),
        sa.Column("png", sa.LargeBinary(), nullable=False),
        sa.Column("width", sa.Integer(), nullable=False),
        sa.Column("height", sa.Integer(), nullable=False),
        sa.Column("detection_id", sa.Integer(), nullable=True),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", app.db.base.UTCDateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["detection_id"],
            ["detections.id"],
            name=op.f("fk_equipment_templates_detection_id_detections"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_equipment_templates")),
        sa.UniqueConstraint(
            "detection_id", "cls", name=op.f("uq_equipment_templates_detection_id")
        ),
    )
    with op.batch_alter_table("equipment_templates", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_equipment_templates_cls"), ["cls"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("equipment_templates", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_equipment_templates_cls"))
    op.drop_table("equipment_templates")

    with op.batch_alter_table("mines", schema=None) as batch_op:
        batch_op.drop_column("suspected_excavator_alarms")

    with op.batch_alter_table("tracks", schema=None) as batch_op:
        batch_op.drop_column("hint_since")
        batch_op.drop_column("hint")
        batch_op.drop_column("motion")

    with op.batch_alter_table("detections", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_detections_plausibility"))
        batch_op.drop_column("physics")
        batch_op.drop_column("plausibility")
