"""notification channels on the outbox (MQTT, e-mail), users' e-mail settings

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import app.db.base

revision = "0013"
down_revision = "0012"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("webhook_outbox", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column(
                "channel", sa.String(length=16), server_default=sa.text("'webhook'"), nullable=False
            )
        )
        batch_op.add_column(sa.Column("target", sa.String(length=300), nullable=True))
        batch_op.add_column(sa.Column("order_key", sa.String(length=80), nullable=True))
        batch_op.alter_column("endpoint_id", existing_type=sa.Integer(), nullable=True)
        batch_op.create_index(
            "ix_webhook_outbox_channel_due", ["channel", "status", "next_attempt_at"], unique=False
        )
        batch_op.create_index(
            "ix_webhook_outbox_channel_target", ["channel", "target", "id"], unique=False
        )

    with op.batch_alter_table("users", schema=None) as batch_op:
        batch_op.add_column(sa.Column("email", sa.String(length=254), nullable=True))
        batch_op.add_column(
            sa.Column(
                "notify_mode", sa.String(length=16), server_default=sa.text("'off'"), nullable=False
            )
        )
        batch_op.add_column(
            sa.Column("digest_minutes", sa.Integer(), server_default=sa.text("60"), nullable=False)
        )
        batch_op.add_column(
            sa.Column("digest_sent_at", app.db.base.UTCDateTime(timezone=True), nullable=True)
        )
        batch_op.add_column(sa.Column("unsubscribe_token", sa.String(length=64), nullable=True))
        batch_op.create_unique_constraint(
            batch_op.f("uq_users_unsubscribe_token"), ["unsubscribe_token"]
        )


def downgrade() -> None:
    with op.batch_alter_table("users", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("uq_users_unsubscribe_token"), type_="unique")
        batch_op.drop_column("unsubscribe_token")
        batch_op.drop_column("digest_sent_at")
        batch_op.drop_column("digest_minutes")
        batch_op.drop_column("notify_mode")
        batch_op.drop_column("email")

    op.execute("DELETE FROM webhook_outbox WHERE endpoint_id IS NULL")
    with op.batch_alter_table("webhook_outbox", schema=None) as batch_op:
        batch_op.drop_index("ix_webhook_outbox_channel_target")
        batch_op.drop_index("ix_webhook_outbox_channel_due")
        batch_op.alter_column("endpoint_id", existing_type=sa.Integer(), nullable=False)
        batch_op.drop_column("order_key")
        batch_op.drop_column("target")
        batch_op.drop_column("channel")
