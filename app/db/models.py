"""The tables of PitWatch as typed SQLAlchemy 2 models."""

from __future__ import annotations

from datetime import date, datetime
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from sqlalchemy import (
    JSON,
    Boolean,
    Column,
    Date,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Table,
    Text,
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from app.db.base import Base, UTCDateTime, utcnow


class User(Base):
    """A person who signs in to the dashboard."""

    __tablename__ = "users"

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    is_active: Mapped[bool] = mapped_column(default=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    # e-mail notifications (issue 20): off, immediate (each new incident) or digest
    email: Mapped[str | None] = mapped_column(String(254))
    notify_mode: Mapped[str] = mapped_column(
        String(16), default="off", server_default=text("'off'")
    )
    digest_minutes: Mapped[int] = mapped_column(Integer, default=60, server_default=text("60"))
    digest_sent_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    # the capability in each mail's unsubscribe link: it can only turn this user's mail off
    unsubscribe_token: Mapped[str | None] = mapped_column(String(64), unique=True)


class UserSession(Base):
    """A signed-in browser session; only the token's hash is stored."""

    __tablename__ = "user_sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime())

    user: Mapped[User] = relationship(lazy="joined")


class LoginAttempt(Base):
    """One sign-in attempt, kept to rate-limit password guessing across processes."""

    __tablename__ = "login_attempts"
    __table_args__ = (Index("ix_login_attempts_username_at", "username", "at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64))
    client_ip: Mapped[str] = mapped_column(String(64), index=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    success: Mapped[bool] = mapped_column(default=False)


class LoginLimit(Base):
    """Failed sign-ins of one key ("u:" user, "a:" address or "p:" pair) in its window."""

    __tablename__ = "login_limits"

    key: Mapped[str] = mapped_column(String(160), primary_key=True)
    failures: Mapped[int] = mapped_column(default=0)
    window_start: Mapped[datetime] = mapped_column(UTCDateTime(), index=True)
    next_at: Mapped[datetime] = mapped_column(UTCDateTime())


class ApiKey(Base):
    """A key for programs; the key itself is shown once and only its hash is kept."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    prefix: Mapped[str] = mapped_column(String(16), index=True)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    scopes: Mapped[list[str]] = mapped_column(JSON)
    created_by: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    last_used_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime())


class AuditEntry(Base):
    """Who changed what configuration, and when."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(String(160))
    action: Mapped[str] = mapped_column(String(64))
    target_type: Mapped[str] = mapped_column(String(32))
    target_id: Mapped[str | None] = mapped_column(String(64))
    __table_args__ = (Index("ix_audit_log_target", "target_type", "target_id"),)
    details: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class Dem(Base):
    """An elevation model, stored as a metric float32 GeoTIFF blob every process can read."""

    __tablename__ = "dems"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    source_filename: Mapped[str | None] = mapped_column(String(255))
    source_crs: Mapped[str] = mapped_column(Text)
    crs_wkt: Mapped[str] = mapped_column(Text)
    crs_name: Mapped[str] = mapped_column(String(200))
    epsg: Mapped[int | None] = mapped_column(Integer)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    resolution_m: Mapped[list[float]] = mapped_column(JSON)
    transform: Mapped[list[float]] = mapped_column(JSON)
    bounds_wgs84: Mapped[list[float]] = mapped_column(JSON)
    min_height_m: Mapped[float] = mapped_column(Float)
    max_height_m: Mapped[float] = mapped_column(Float)
    nodata_fraction: Mapped[float] = mapped_column(Float)
    resampled: Mapped[bool] = mapped_column(default=False)
    height_sigma_m: Mapped[float] = mapped_column(Float, default=5.0, server_default="5.0")
    sha256: Mapped[str] = mapped_column(String(64))
    # the transformation between crs_wkt and WGS84 (app.geo.datums.DatumLink.record)
    datum_transformation: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # set: this DEM is a survey patch of that base DEM, flown at surveyed_at
    base_dem_id: Mapped[int | None] = mapped_column(
        ForeignKey("dems.id", ondelete="CASCADE"), index=True
    )
    surveyed_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class DemBlob(Base):
    """A DEM's stored GeoTIFF, in a row of its own: on SQLite a blob in the middle of the
    DEM's row made every read of the row's later columns walk its overflow pages."""

    __tablename__ = "dem_blobs"

    dem_id: Mapped[int] = mapped_column(ForeignKey("dems.id", ondelete="CASCADE"), primary_key=True)
    data: Mapped[bytes] = mapped_column(LargeBinary)


camera_mines = Table(
    "camera_mines",
    Base.metadata,
    Column("camera_id", ForeignKey("cameras.id", ondelete="CASCADE"), primary_key=True),
    Column("mine_id", ForeignKey("mines.id", ondelete="CASCADE"), primary_key=True),
)


class Mine(Base):
    """A licensed mine and its licensed area (GeoJSON, WGS84)."""

    __tablename__ = "mines"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    licence_no: Mapped[str] = mapped_column(String(100), unique=True)
    valid_from: Mapped[date | None] = mapped_column(Date)
    valid_to: Mapped[date | None] = mapped_column(Date)
    licensed_area: Mapped[dict[str, Any]] = mapped_column(JSON)
    source_crs: Mapped[str] = mapped_column(Text)
    datum_transformation: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    area_m2: Mapped[float] = mapped_column(Float)
    warning_band_m: Mapped[float] = mapped_column(Float, default=20.0)
    cross_border_radius_m: Mapped[float] = mapped_column(Float, default=500.0)
    # alarm rules for this mine; None = the global settings
    alarm_inertia: Mapped[int | None] = mapped_column(Integer)
    alarm_min_dwell_s: Mapped[float | None] = mapped_column(Float)
    # a truck track hinted `suspected_excavator` is judged as an excavator by the alarm rule
    suspected_excavator_alarms: Mapped[bool] = mapped_column(
        Boolean, default=False, server_default=false()
    )
    # the licence's elevation range (开采标高), metres in the DEM's vertical datum
    min_elevation_m: Mapped[float | None] = mapped_column(Float)
    max_elevation_m: Mapped[float | None] = mapped_column(Float)
    vertical_datum: Mapped[str | None] = mapped_column(String(120))  # as the licence names it
    # per polygon part of licensed_area, in order: None or {min_elevation_m, max_elevation_m}
    part_elevations: Mapped[list[Any] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class RestrictedZone(Base):
    """An area no equipment may enter (GeoJSON, WGS84)."""

    __tablename__ = "restricted_zones"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    description: Mapped[str] = mapped_column(Text, default="")
    area: Mapped[dict[str, Any]] = mapped_column(JSON)
    source_crs: Mapped[str] = mapped_column(Text)
    datum_transformation: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    area_m2: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class SiteTransformation(Base):
    """A site's own datum transformation to WGS84, registered once and referred to by name."""

    __tablename__ = "site_transformations"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    towgs84: Mapped[list[float] | None] = mapped_column(JSON)
    convention: Mapped[str | None] = mapped_column(String(20))
    pipeline: Mapped[str | None] = mapped_column(Text)
    accuracy_m: Mapped[float | None] = mapped_column(Float)
    created_by: Mapped[str] = mapped_column(String(160))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


def redact_url(url: str | None) -> str | None:
    """A source URL as it may be shown: scheme, host, port and path, without user name,
    password, query or fragment, and with any path segment that names a password or user
    cut (some cameras take them there); never raises."""
    if not url:
        return None
    try:
        parts = urlsplit(url)
        host = parts.hostname or ""
        if ":" in host:
            host = f"[{host}]"  # IPv6
        if parts.port:
            host = f"{host}:{parts.port}"
    except ValueError:
        return f"{url.split(':', 1)[0]}://***"
    if parts.username or parts.password:
        host = f"***@{host}"
    secret = ("user", "pass", "pwd", "auth", "token", "key")
    path = "/".join(
        "***" if any(w in seg.lower() for w in secret) else seg for seg in parts.path.split("/")
    )
    return urlunsplit((parts.scheme, host, path, "", ""))


class Camera(Base):
    """A PTZ camera on a tower or hill top."""

    __tablename__ = "cameras"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    latitude: Mapped[float] = mapped_column(Float)
    longitude: Mapped[float] = mapped_column(Float)
    height_m: Mapped[float | None] = mapped_column(Float)
    mast_height_m: Mapped[float | None] = mapped_column(Float)
    ground_height_m: Mapped[float] = mapped_column(Float)
    image_width: Mapped[int] = mapped_column(Integer)
    image_height: Mapped[int] = mapped_column(Integer)
    dem_id: Mapped[int] = mapped_column(ForeignKey("dems.id", ondelete="RESTRICT"), index=True)
    max_range_m: Mapped[float] = mapped_column(Float, default=20000.0, server_default="20000.0")
    last_activity_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    offline_notified_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    checked_at: Mapped[datetime | None] = mapped_column(UTCDateTime())  # the last health check
    # the measured pose error (degrees) while it exceeds the threshold: positions get a wider
    # sigma until the calibration is corrected; None when the pose is trusted
    pose_error_deg: Mapped[float | None] = mapped_column(Float)
    # live video (app/services/live.py): the source the server opens while someone watches
    # (http(s) MJPEG or rtsp(s); may hold credentials: never answered whole) and its caps
    live_url: Mapped[str | None] = mapped_column(String(2000))
    live_max_fps: Mapped[float] = mapped_column(Float, default=5.0, server_default="5.0")
    live_max_width: Mapped[int] = mapped_column(Integer, default=1280, server_default="1280")
    live_max_kbps: Mapped[int] = mapped_column(Integer, default=4000, server_default="4000")
    # the patrol the detector side runs: {"presets": [{name, pan, tilt, zoom, dwell_s}],
    # "resume_after_s": s, "enabled": bool} (app/services/patrols.py); None: no patrol
    patrol: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)

    mines: Mapped[list[Mine]] = relationship(secondary=camera_mines, lazy="selectin")

    @property
    def mine_ids(self) -> list[int]:
        """Ids of the monitored mines, sorted."""
        return sorted(m.id for m in self.mines)

    @property
    def live_source(self) -> str | None:
        """The live source URL without its credentials."""
        return redact_url(self.live_url)

    @property
    def effective_height_m(self) -> float:
        """Height of the camera centre in the DEM datum."""
        if self.height_m is not None:
            return self.height_m
        return self.ground_height_m + (self.mast_height_m or 0.0)


class CameraCalibration(Base):
    """One calibration version of a camera; exactly one per camera is active."""

    __tablename__ = "camera_calibrations"
    __table_args__ = (UniqueConstraint("camera_id", "version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("cameras.id", ondelete="CASCADE"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    intrinsics: Mapped[dict[str, Any]] = mapped_column(JSON)
    mount: Mapped[dict[str, Any]] = mapped_column(JSON)
    refraction_k: Mapped[float] = mapped_column(Float)
    pixel_sigma_px: Mapped[float] = mapped_column(Float, default=1.0)
    calibration_sigma_deg: Mapped[float] = mapped_column(Float, default=0.05)
    method: Mapped[str] = mapped_column(String(32), default="manual")
    # a fitted camera position {latitude, longitude, height_m}; overrides the camera's own
    position: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # how the head's reported PTZ becomes native readings (app/geo/ptz_mapping.PtzMapping)
    ptz_mapping: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    report_png: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True)
    provenance: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    is_active: Mapped[bool] = mapped_column(default=False)
    created_by: Mapped[str] = mapped_column(String(160))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


from app.db import alarm_models as _alarm_models  # noqa: E402,F401  (registers the tables)
from app.db import command_models as _command_models  # noqa: E402,F401
from app.db import detection_models as _detection_models  # noqa: E402,F401
from app.db import event_models as _event_models  # noqa: E402,F401
from app.db import frame_models as _frame_models  # noqa: E402,F401
from app.db import pose_models as _pose_models  # noqa: E402,F401
from app.db import webhook_models as _webhook_models  # noqa: E402,F401
