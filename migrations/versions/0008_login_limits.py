"""login limits counted per user, address and (user, address) pair

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import app.db.base

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "login_limits",
        sa.Column("key", sa.String(length=160), nullable=False),
        sa.Column("failures", sa.Integer(), nullable=False),
        sa.Column("window_start", app.db.base.UTCDateTime(timezone=True), nullable=False),
        sa.Column("next_at", app.db.base.UTCDateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("key", name=op.f("pk_login_limits")),
    )
    op.create_index(
        op.f("ix_login_limits_window_start"), "login_limits", ["window_start"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_login_limits_window_start"), table_name="login_limits")
    op.drop_table("login_limits")
