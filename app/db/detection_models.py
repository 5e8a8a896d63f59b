"""Detections, equipment tracks and idempotency records of detector clients."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from app.db.base import Base, UTCDateTime, utcnow


class Track(Base):
    """One piece of equipment followed over time, with its current alarming streak."""

    __tablename__ = "tracks"
    __table_args__ = (UniqueConstraint("camera_id", "client_track_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"), index=True)
    client_track_id: Mapped[str | None] = mapped_column(String(100))
    cls: Mapped[str] = mapped_column(String(40))
    first_seen_at: Mapped[datetime] = mapped_column(UTCDateTime())
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    last_latitude: Mapped[float | None] = mapped_column(Float)
    last_longitude: Mapped[float | None] = mapped_column(Float)
    detection_count: Mapped[int] = mapped_column(Integer, default=0)
    streak_key: Mapped[str | None] = mapped_column(String(64))  # "kind:mine:zone"
    streak_count: Mapped[int] = mapped_column(Integer, default=0)
    streak_started_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    # the machine across cameras this camera track is a member of
    site_track_id: Mapped[int | None] = mapped_column(
        ForeignKey("site_tracks.id", ondelete="SET NULL"), index=True
    )
    # the ground motion filter's state (app/geo/motion.py), speed and acceleration with sigmas
    motion: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # a re-labelling hint for the supervisor, e.g. "suspected_excavator" (app/rules/physics.py)
    hint: Mapped[str | None] = mapped_column(String(32))
    hint_since: Mapped[datetime | None] = mapped_column(UTCDateTime())


class SiteTrack(Base):
    """One machine across cameras: camera tracks associated by position, class and time."""

    __tablename__ = "site_tracks"

    id: Mapped[int] = mapped_column(primary_key=True)
    cls: Mapped[str] = mapped_column(String(40))
    first_seen_at: Mapped[datetime] = mapped_column(UTCDateTime())
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    # the member whose streak the alarm rule runs on
    lead_track_id: Mapped[int | None] = mapped_column(Integer)
    camera_ids: Mapped[list[int]] = mapped_column(JSON, default=list)
    last_latitude: Mapped[float | None] = mapped_column(Float)
    last_longitude: Mapped[float | None] = mapped_column(Float)
    last_height_m: Mapped[float | None] = mapped_column(Float)
    last_source: Mapped[str | None] = mapped_column(String(8))
    point_count: Mapped[int] = mapped_column(Integer, default=0)


class SiteTrackPoint(Base):
    """A position of a site track: fused from several cameras' rays, or one camera's."""

    __tablename__ = "site_track_points"

    id: Mapped[int] = mapped_column(primary_key=True)
    site_track_id: Mapped[int] = mapped_column(
        ForeignKey("site_tracks.id", ondelete="CASCADE"), index=True
    )
    captured_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    latitude: Mapped[float] = mapped_column(Float)
    longitude: Mapped[float] = mapped_column(Float)
    height_m: Mapped[float | None] = mapped_column(Float)
    source: Mapped[str] = mapped_column(String(8))  # fused | single
    sigma_m: Mapped[float | None] = mapped_column(Float)  # 1-sigma horizontal, larger axis
    cov_enu: Mapped[list[Any] | None] = mapped_column(JSON)  # 3x3 (fused) or 2x2, m²
    sigma_z_m: Mapped[float | None] = mapped_column(Float)
    intersection_angle_deg: Mapped[float | None] = mapped_column(Float)
    camera_ids: Mapped[list[int]] = mapped_column(JSON, default=list)
    detection_ids: Mapped[list[int]] = mapped_column(JSON, default=list)


class Detection(Base):
    """One reported object: where it is, how it relates to the licences, its track."""

    __tablename__ = "detections"

    id: Mapped[int] = mapped_column(primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"), index=True)
    track_id: Mapped[int | None] = mapped_column(
        ForeignKey("tracks.id", ondelete="SET NULL"), index=True
    )
    frame_id: Mapped[str | None] = mapped_column(ForeignKey("frames.id", ondelete="SET NULL"))
    alarm_id: Mapped[int | None] = mapped_column(
        ForeignKey("alarms.id", ondelete="SET NULL"), index=True
    )
    captured_at: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    cls: Mapped[str] = mapped_column(String(40))
    confidence: Mapped[float | None] = mapped_column(Float)
    bbox: Mapped[list[float]] = mapped_column(JSON)
    ground_u: Mapped[float] = mapped_column(Float)
    ground_v: Mapped[float] = mapped_column(Float)
    pan: Mapped[float] = mapped_column(Float)
    tilt: Mapped[float] = mapped_column(Float)
    zoom: Mapped[float] = mapped_column(Float)
    status: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str | None] = mapped_column(Text)
    latitude: Mapped[float | None] = mapped_column(Float)
    longitude: Mapped[float | None] = mapped_column(Float)
    height_m: Mapped[float | None] = mapped_column(Float)
    range_m: Mapped[float | None] = mapped_column(Float)
    uncertainty: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    relation: Mapped[str] = mapped_column(String(24), index=True)
    mine_id: Mapped[int | None] = mapped_column(ForeignKey("mines.id", ondelete="SET NULL"))
    zone_id: Mapped[int | None] = mapped_column(
        ForeignKey("restricted_zones.id", ondelete="SET NULL")
    )
    distance_m: Mapped[float | None] = mapped_column(Float)
    p_outside: Mapped[float | None] = mapped_column(Float)
    site_track_id: Mapped[int | None] = mapped_column(Integer, index=True)
    # "fused" (latitude/longitude/height_m from several cameras' rays) or "single" (this
    # camera's ray on the terrain); when fused, this camera's own terrain hit is kept here
    position_source: Mapped[str | None] = mapped_column(String(8))
    single_position: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # physics (app/rules/physics.py): plausible | too_small | too_large | too_fast | airborne,
    # None when not judged; an implausible detection is stored but raises no alarm
    plausibility: Mapped[str | None] = mapped_column(String(16), index=True)
    physics: Mapped[dict[str, Any] | None] = mapped_column(JSON)  # the measured values
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class EquipmentTemplate(Base):
    """A silhouette of a machine (grey PNG) the motion detector matches its blobs against."""

    __tablename__ = "equipment_templates"
    __table_args__ = (UniqueConstraint("detection_id", "cls"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    cls: Mapped[str] = mapped_column(String(40), index=True)
    png: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    detection_id: Mapped[int | None] = mapped_column(
        ForeignKey("detections.id", ondelete="SET NULL")
    )
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class IdempotencyRecord(Base):
    """The first response to a request sent with an Idempotency-Key."""

    __tablename__ = "idempotency_keys"
    __table_args__ = (UniqueConstraint("actor", "key"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    actor: Mapped[str] = mapped_column(String(160))
    key: Mapped[str] = mapped_column(String(200))
    body_sha256: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int] = mapped_column(Integer)
    response: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
