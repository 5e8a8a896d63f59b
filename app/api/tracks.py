"""Site tracks: one machine across cameras, with its fused path (issue 19)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from pydantic import Field

from app.api.deps import DB, Reader, get_settings
from app.api.params import Bound, Id, Paging
from app.api.physics_schemas import HINT_DOC, HintName
from app.api.schemas import Out
from app.services import site_tracks

router = APIRouter(tags=["tracks"])
Source = Literal["fused", "single"]


class MemberTrack(Out):
    """A camera track that is part of the site track."""

    id: int
    camera_id: int
    client_track_id: str | None = Field(description="the detector's own track id, if it sent one")


class SiteTrackOut(Out):
    """One machine across cameras: its member camera tracks and newest position."""

    id: int
    cls: str
    first_seen_at: datetime
    last_seen_at: datetime
    camera_ids: list[int] = Field(description="the cameras that have seen it")
    last_latitude: float | None
    last_longitude: float | None
    last_height_m: float | None = Field(
        description="height of the newest position in the DEMs' vertical datum"
    )
    last_source: Source | None = Field(
        description="fused: the rays of several cameras intersected; single: one camera's DEM hit"
    )
    last_sigma_m: float | None = Field(
        description="1-sigma horizontal radius (larger axis) of the newest position"
    )
    point_count: int
    member_tracks: list[MemberTrack]
    open_alarm_ids: list[int] = Field(description="its alarms whose status is open")
    speed_mps: float | None = Field(
        default=None,
        description="ground speed, m/s, of the member camera track seen last (its "
        "constant-acceleration Kalman filter on the located path)",
    )
    speed_sigma_mps: float | None = Field(default=None, description="1-sigma of speed_mps")
    accel_mps2: float | None = Field(default=None, description="ground acceleration, m/s²")
    accel_sigma_mps2: float | None = Field(default=None, description="1-sigma of accel_mps2")
    speed_updates: int = Field(default=0, description="sightings the speed is estimated from")
    hint: HintName | None = Field(default=None, description=HINT_DOC)
    hint_since: datetime | None = Field(
        default=None, description="capture time of the sighting that gave the hint"
    )


class SiteTrackPointOut(Out):
    """One position of the path."""

    captured_at: datetime
    latitude: float
    longitude: float
    height_m: float | None
    source: Source
    sigma_m: float | None = Field(description="1-sigma horizontal radius (larger axis), m")
    sigma_z_m: float | None = Field(description="1-sigma vertical, m (fused points)")
    semi_major_m: float | None = Field(description="1-sigma horizontal ellipse, from cov_enu")
    semi_minor_m: float | None
    azimuth_deg: float | None = Field(description="of the major axis, clockwise from north")
    intersection_angle_deg: float | None = Field(
        description="widest angle between the rays (fused points)"
    )
    camera_ids: list[int]
    detection_ids: list[int]


class SiteTrackDetail(SiteTrackOut):
    """A site track with its path, oldest point first."""

    points: list[SiteTrackPointOut]
    points_truncated: bool = Field(description="older points (before these) were left out")


class SiteTrackList(Out):
    """One page of site tracks, newest first."""

    items: list[SiteTrackOut]
    next_cursor: str | None


@router.get("/tracks", response_model=SiteTrackList)
def list_tracks(
    request: Request,
    db: DB,
    _: Reader,
    page: Paging,
    since: Annotated[
        Bound | None, Query(description="last seen at or after (default: the last 10 minutes)")
    ] = None,
    active: Annotated[
        bool,
        Query(description="only those seen within the tracking time gate (PITWATCH_TRACK_GATE_S)"),
    ] = False,
) -> dict[str, Any]:
    """Site tracks seen since `since`, or still active; newest first."""
    gate = get_settings(request).track_gate_s if active else None
    items, nxt = site_tracks.list_tracks(db, since, gate, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.get("/tracks/{track_id}", response_model=SiteTrackDetail)
def get_track(
    track_id: Id,
    db: DB,
    _: Reader,
    since: Annotated[Bound | None, Query(description="points captured at or after")] = None,
    limit: Annotated[
        int, Query(ge=1, le=site_tracks.POINTS_MAX, description="the newest this many points")
    ] = 1000,
) -> dict[str, Any]:
    """A site track with its fused path: each point's source (fused / single camera), its
    sigma and ellipse, the cameras and detections it came from."""
    return site_tracks.get_track(db, track_id, since, limit)
