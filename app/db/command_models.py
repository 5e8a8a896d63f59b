"""Commands queued for a camera's head ("look there", a preset, a patrol change), carried
out by the detector side that can reach the camera (app/services/commands.py)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, Index, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.db.base import Base, UTCDateTime, utcnow


class CameraCommand(Base):
    """One command: queued → sent (to a detector) → done | failed (or lost: unreported); or
    superseded / expired while queued."""

    __tablename__ = "camera_commands"
    __table_args__ = (
        Index("ix_camera_commands_camera_status", "camera_id", "status"),
        Index("ix_camera_commands_camera_kind_created", "camera_id", "kind", "created_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(16))  # goto | patrol
    # native PTZ (the calibration's degrees and zoom) and the head's own values (the
    # calibration's PTZ mapping applied; None for a head driven in native degrees)
    pan: Mapped[float | None] = mapped_column(Float)
    tilt: Mapped[float | None] = mapped_column(Float)
    zoom: Mapped[float | None] = mapped_column(Float)
    raw: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    target: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)  # what was asked
    resume_after_s: Mapped[float | None] = mapped_column(Float)  # patrol resumes after
    status: Mapped[str] = mapped_column(String(16), default="queued")
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text)
    created_by: Mapped[str] = mapped_column(String(160))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime())
    sent_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    done_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
