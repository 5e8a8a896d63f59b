"""Camera pose and health: reference views of a calibration version and the checks of
frames against them (pose error from image registration or the skyline, image health)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Boolean, Float, ForeignKey, Index, Integer, LargeBinary, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.db.base import Base, UTCDateTime, utcnow


class ReferenceView(Base):
    """A frame captured at a known PTZ right after a calibration: what the camera should see."""

    __tablename__ = "reference_views"
    __table_args__ = (Index("ix_reference_views_calibration", "calibration_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"), index=True)
    calibration_id: Mapped[int] = mapped_column(
        ForeignKey("camera_calibrations.id", ondelete="CASCADE")
    )
    source: Mapped[str] = mapped_column(String(16))  # manual | auto
    frame_id: Mapped[str | None] = mapped_column(String(32))  # the frame it was copied from
    captured_at: Mapped[datetime] = mapped_column(UTCDateTime())
    pan: Mapped[float] = mapped_column(Float)
    tilt: Mapped[float] = mapped_column(Float)
    zoom: Mapped[float] = mapped_column(Float)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    jpeg: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    created_by: Mapped[str] = mapped_column(String(160))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class CameraCheck(Base):
    """One check of a camera's frame: image health and, where it could be measured, the pose
    error (degrees) against a reference view or the DEM skyline."""

    __tablename__ = "camera_checks"
    __table_args__ = (Index("ix_camera_checks_camera_at", "camera_id", "checked_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"))
    calibration_version: Mapped[int | None] = mapped_column(Integer)
    frame_id: Mapped[str] = mapped_column(String(32))
    captured_at: Mapped[datetime] = mapped_column(UTCDateTime())
    checked_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    verdict: Mapped[str] = mapped_column(String(16))  # image health: ok | dark | blurred | …
    sharpness: Mapped[float] = mapped_column(Float)
    brightness: Mapped[float] = mapped_column(Float)
    contrast: Mapped[float] = mapped_column(Float)
    scene_change: Mapped[float | None] = mapped_column(Float)
    reference_view_id: Mapped[int | None] = mapped_column(
        ForeignKey("reference_views.id", ondelete="SET NULL")
    )
    pose_method: Mapped[str | None] = mapped_column(String(16))  # registration | skyline
    pose_ok: Mapped[bool] = mapped_column(Boolean, default=False)
    pose_reason: Mapped[str] = mapped_column(Text, default="")
    pan_error_deg: Mapped[float | None] = mapped_column(Float)
    tilt_error_deg: Mapped[float | None] = mapped_column(Float)
    roll_error_deg: Mapped[float | None] = mapped_column(Float)
    sigma_deg: Mapped[float | None] = mapped_column(Float)
    inliers: Mapped[int | None] = mapped_column(Integer)
    error_m: Mapped[float | None] = mapped_column(Float)  # at the median detection range
    details: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
