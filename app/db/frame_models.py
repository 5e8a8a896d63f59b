"""Camera pictures (JPEG) with the PTZ state they were taken at."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    false,
)
from sqlalchemy.orm import Mapped, mapped_column

from app.db.base import Base, UTCDateTime, utcnow


class Frame(Base):
    """A camera picture (JPEG) with the PTZ state it was taken at."""

    __tablename__ = "frames"
    __table_args__ = (Index("ix_frames_camera_captured", "camera_id", "captured_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"))
    captured_at: Mapped[datetime] = mapped_column(UTCDateTime())
    pan: Mapped[float] = mapped_column(Float)
    tilt: Mapped[float] = mapped_column(Float)
    zoom: Mapped[float] = mapped_column(Float)
    # what the head reported when it was not in native degrees: {space, pan, tilt, zoom}
    ptz_raw: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    moving: Mapped[bool] = mapped_column(default=False, server_default=false())
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    bytes: Mapped[int] = mapped_column(Integer)
    jpeg: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    is_evidence: Mapped[bool] = mapped_column(default=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
