"""Alarm episodes of equipment tracks, and the incidents they group into."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
)
from sqlalchemy.orm import Mapped, mapped_column

from app.db.base import Base, UTCDateTime, utcnow


class Incident(Base):
    """Alarm episodes of one machine or mine, handled once (app/rules/incidents.py)."""

    __tablename__ = "incidents"

    id: Mapped[int] = mapped_column(primary_key=True)
    family: Mapped[str] = mapped_column(String(24))
    kind: Mapped[str] = mapped_column(String(24), index=True)  # the most serious kind seen
    kinds: Mapped[list[str]] = mapped_column(JSON, default=list)
    level: Mapped[str] = mapped_column(String(16), index=True)
    status: Mapped[str] = mapped_column(String(16), default="open", index=True)
    mine_id: Mapped[int | None] = mapped_column(
        ForeignKey("mines.id", ondelete="SET NULL"), index=True
    )
    zone_id: Mapped[int | None] = mapped_column(
        ForeignKey("restricted_zones.id", ondelete="SET NULL")
    )
    camera_ids: Mapped[list[int]] = mapped_column(JSON, default=list)
    track_ids: Mapped[list[int]] = mapped_column(JSON, default=list)
    opened_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    episode_count: Mapped[int] = mapped_column(Integer, default=0)
    detection_count: Mapped[int] = mapped_column(Integer, default=0)
    time_outside_s: Mapped[float] = mapped_column(Float, default=0.0)
    max_distance_outside_m: Mapped[float | None] = mapped_column(Float)
    alerted_level: Mapped[str | None] = mapped_column(String(16))
    alerted_distance_m: Mapped[float | None] = mapped_column(Float)
    latitude: Mapped[float] = mapped_column(Float)
    longitude: Mapped[float] = mapped_column(Float)
    acknowledged_by: Mapped[str | None] = mapped_column(String(160))
    acknowledged_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    resolved_by: Mapped[str | None] = mapped_column(String(160))
    resolved_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    disposition: Mapped[str | None] = mapped_column(String(16))
    note: Mapped[str] = mapped_column(Text, default="")
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class Alarm(Base):
    """One alarm episode of a (track, kind, mine or zone)."""

    __tablename__ = "alarms"
    __table_args__ = (Index("ix_alarms_track_kind", "track_id", "kind"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(24), index=True)
    status: Mapped[str] = mapped_column(String(16), default="open", index=True)
    mine_id: Mapped[int | None] = mapped_column(
        ForeignKey("mines.id", ondelete="SET NULL"), index=True
    )
    zone_id: Mapped[int | None] = mapped_column(
        ForeignKey("restricted_zones.id", ondelete="SET NULL")
    )
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"), index=True)
    # no track for a camera_fault alarm (the camera itself is the subject)
    track_id: Mapped[int | None] = mapped_column(ForeignKey("tracks.id", ondelete="CASCADE"))
    # the machine across cameras, and the cameras whose detections fed this alarm
    site_track_id: Mapped[int | None] = mapped_column(Integer, index=True)
    camera_ids: Mapped[list[int] | None] = mapped_column(JSON)
    incident_id: Mapped[int | None] = mapped_column(
        ForeignKey("incidents.id", ondelete="SET NULL"), index=True
    )
    opened_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime())
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    end_reason: Mapped[str | None] = mapped_column(String(32))
    detection_count: Mapped[int] = mapped_column(Integer, default=0)
    latitude: Mapped[float] = mapped_column(Float)
    longitude: Mapped[float] = mapped_column(Float)
    uncertainty: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    max_distance_outside_m: Mapped[float | None] = mapped_column(Float)
    opening_detection_id: Mapped[int | None] = mapped_column(Integer)
    evidence_frame_id: Mapped[str | None] = mapped_column(
        ForeignKey("frames.id", ondelete="SET NULL")
    )
    acknowledged_by: Mapped[str | None] = mapped_column(String(160))
    acknowledged_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    resolved_by: Mapped[str | None] = mapped_column(String(160))
    resolved_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    disposition: Mapped[str | None] = mapped_column(String(16))
    note: Mapped[str] = mapped_column(Text, default="")
    last_webhook_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)
