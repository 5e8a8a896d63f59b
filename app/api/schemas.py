"""Base classes of request and response bodies, and the answer types several routers share."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Generic, Literal, TypeVar

from pydantic import AliasChoices, BaseModel, ConfigDict, Field

from app.api.physics_schemas import PLAUSIBILITY_DOC, PhysicsOut, PlausibilityName
from app.rules.kinds import (
    AlarmKindName,
    AlarmStatusName,
    DetectionStatusName,
    DispositionName,
    RelationName,
)

T = TypeVar("T")

# what a detection's `status` can be: its ground point was found, or not (see `reason`)
DetectionStatus = DetectionStatusName


class In(BaseModel):
    """A request body: unknown fields and NaN/Infinity are refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, str_strip_whitespace=True)


class Out(BaseModel):
    """A response body, buildable from ORM objects."""

    model_config = ConfigDict(from_attributes=True)


class DemFacts(Out):
    """What every stored DEM answer says of its grid: size, cells, heights, sigma."""

    resampled: bool
    width: int
    height: int
    resolution_m: list[float]
    bounds_wgs84: list[float]
    min_height_m: float
    max_height_m: float
    nodata_fraction: float
    height_sigma_m: float


class ListOf(BaseModel, Generic[T]):
    """One page of a list."""

    items: list[T]
    next_cursor: str | None


def deprecated_alias(of: str, **field: Any) -> Any:
    """A field that repeats `of` under its old name, for one release (DESIGN.md §9)."""
    note = f"deprecated alias of {of} (same value), removed after one release"
    return Field(deprecated=note, description=note, **field)


class Uncertainty(Out):
    """The 1-sigma ground error ellipse of a located point."""

    semi_major_m: float
    semi_minor_m: float
    azimuth_deg: float = Field(description="of the major axis, clockwise from north")


PositionSource = Literal["fused", "single"]


class SinglePosition(Out):
    """One camera's own terrain hit of a detection whose position was fused."""

    latitude: float | None
    longitude: float | None
    height_m: float | None


class DetectionOut(Out):
    """A stored detection (GET /detections, an alarm's detections)."""

    id: int
    captured_at: datetime
    cls: str = Field(serialization_alias="class")
    confidence: float | None
    bbox: list[float]
    status: DetectionStatus
    reason: str | None
    latitude: float | None
    longitude: float | None
    relation: RelationName
    mine_id: int | None
    boundary_distance_m: float | None = Field(
        validation_alias=AliasChoices("boundary_distance_m", "distance_m"),
        description="signed distance to the deciding licence edge, positive outside",
    )
    distance_m: float | None = deprecated_alias(
        "boundary_distance_m", validation_alias=AliasChoices("distance_m", "boundary_distance_m")
    )
    p_outside: float | None
    uncertainty: Uncertainty | None
    frame_id: str | None
    camera_id: int
    track_id: int | None
    site_track_id: int | None = None
    height_m: float | None = None
    position_source: PositionSource | None = None
    single_position: SinglePosition | None = None
    alarm_id: int | None
    zone_id: int | None
    plausibility: PlausibilityName | None = Field(default=None, description=PLAUSIBILITY_DOC)
    physics: PhysicsOut | None = Field(
        default=None, description="the measured size and speed behind the verdict"
    )


class AlarmOut(Out):
    """An alarm episode."""

    id: int
    kind: AlarmKindName
    status: AlarmStatusName
    mine_id: int | None
    zone_id: int | None
    camera_id: int
    track_id: int | None = Field(description="none for a camera_fault alarm")
    site_track_id: int | None = Field(
        default=None, description="the machine across cameras (GET /tracks/{id})"
    )
    camera_ids: list[int] | None = Field(
        default=None, description="the cameras whose detections fed the alarm"
    )
    incident_id: int | None = Field(description="the incident the episode belongs to")
    opened_at: datetime
    last_seen_at: datetime
    ended_at: datetime | None
    end_reason: str | None = Field(
        description="why the episode ended: an end reason of GET /vocabulary, or the kind "
        "of the alarming relation that followed"
    )
    detection_count: int
    latitude: float
    longitude: float
    uncertainty: Uncertainty | None
    max_distance_outside_m: float | None
    evidence_frame_id: str | None
    acknowledged_by: str | None
    acknowledged_at: datetime | None
    resolved_by: str | None
    resolved_at: datetime | None
    disposition: DispositionName | None
    note: str


class AlarmAuditOut(Out):
    """One step of an alarm's audit trail."""

    at: datetime
    actor: str
    action: str
    details: dict[str, Any]
