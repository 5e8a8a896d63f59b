"""Alarms: list, detail, workflow, evidence, exports and statistics."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query
from fastapi.responses import JSONResponse, Response
from pydantic import Field

from app.api.deps import DB, Operator, Reader
from app.api.params import Bound, Paging
from app.api.schemas import In, Out
from app.services import alarms as alarm_service
from app.services import evidence

router = APIRouter(tags=["alarms"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
Kind = Literal[
    "cross_border", "illegal_mining", "expired_licence", "restricted_zone", "near_boundary"
]


class AlarmOut(Out):
    """An alarm episode."""

    id: int
    kind: str
    status: str
    mine_id: int | None
    zone_id: int | None
    camera_id: int
    track_id: int
    opened_at: datetime
    last_seen_at: datetime
    ended_at: datetime | None
    end_reason: str | None
    detection_count: int
    latitude: float
    longitude: float
    uncertainty: dict[str, Any] | None
    max_distance_outside_m: float | None
    evidence_frame_id: str | None
    acknowledged_by: str | None
    acknowledged_at: datetime | None
    resolved_by: str | None
    resolved_at: datetime | None
    disposition: str | None
    note: str


class DetectionOut(Out):
    """A stored detection."""

    id: int
    captured_at: datetime
    cls: str = Field(serialization_alias="class")
    confidence: float | None
    bbox: list[float]
    status: str
    reason: str | None
    latitude: float | None
    longitude: float | None
    relation: str
    mine_id: int | None
    distance_m: float | None
    p_outside: float | None
    uncertainty: dict[str, Any] | None
    frame_id: str | None
    camera_id: int
    track_id: int | None
    alarm_id: int | None
    zone_id: int | None


class AuditOut(Out):
    """One step of an alarm's audit trail."""

    at: datetime
    actor: str
    action: str
    details: dict[str, Any]


class AlarmDetail(Out):
    """An alarm with its detections, track path and audit trail."""

    alarm: AlarmOut
    detections: list[DetectionOut]
    track_path: dict[str, Any]
    audit: list[AuditOut]
    evidence_url: str | None


class AlarmList(Out):
    """One page of alarms."""

    items: list[AlarmOut]
    next_cursor: str | None


def alarm_filter(
    status: Annotated[Literal["open", "acknowledged", "resolved"] | None, Query()] = None,
    kind: Annotated[Kind | None, Query()] = None,
    mine_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    camera_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    since: Annotated[Bound | None, Query(description="opened at or after")] = None,
    until: Annotated[Bound | None, Query(description="opened before")] = None,
) -> alarm_service.AlarmFilter:
    """The list filters."""
    return alarm_service.AlarmFilter(status, kind, mine_id, camera_id, since, until)


Filter = Annotated[alarm_service.AlarmFilter, Depends(alarm_filter)]


@router.get("/alarms", response_model=AlarmList)
def list_alarms(db: DB, _: Reader, f: Filter, page: Paging) -> dict[str, Any]:
    """Alarms, newest first, filtered."""
    items, nxt = alarm_service.list_alarms(db, f, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.get("/alarms/export.csv", response_class=Response)
def export_csv(db: DB, _: Reader, f: Filter) -> Response:
    """The filtered alarms as CSV."""
    return Response(
        alarm_service.export_csv(db, f),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": 'attachment; filename="alarms.csv"'},
    )


@router.get("/alarms/export.geojson")
def export_geojson(db: DB, _: Reader, f: Filter) -> JSONResponse:
    """The filtered alarms as a GeoJSON FeatureCollection."""
    return JSONResponse(
        alarm_service.export_geojson(db, f),
        media_type="application/geo+json",
        headers={"Content-Disposition": 'attachment; filename="alarms.geojson"'},
    )


@router.get("/alarms/{alarm_id}", response_model=AlarmDetail, response_model_by_alias=True)
def get_alarm(alarm_id: Id, db: DB, _: Reader) -> dict[str, Any]:
    """An alarm with its detections, track path and audit trail."""
    d = alarm_service.detail(db, alarm_id)
    url = f"/api/v1/alarms/{alarm_id}/evidence.jpg" if d["alarm"].evidence_frame_id else None
    return {**d, "evidence_url": url}


class AckIn(In):
    """An acknowledgement."""

    note: str = Field(default="", max_length=4000)


class ResolveIn(In):
    """A resolution."""

    disposition: Literal["confirmed", "false_positive"]
    note: str = Field(default="", max_length=4000)


@router.post("/alarms/{alarm_id}/acknowledge", response_model=AlarmOut)
def acknowledge(alarm_id: Id, body: AckIn, db: DB, who: Operator) -> Any:
    """Mark an open alarm as being handled."""
    a = alarm_service.acknowledge(db, alarm_id, who.actor, body.note)
    db.commit()
    return a


@router.post("/alarms/{alarm_id}/resolve", response_model=AlarmOut)
def resolve(alarm_id: Id, body: ResolveIn, db: DB, who: Operator) -> Any:
    """Close an alarm as confirmed or a false positive."""
    a = alarm_service.resolve(db, alarm_id, who.actor, body.disposition, body.note)
    db.commit()
    return a


@router.get("/alarms/{alarm_id}/evidence.jpg", response_class=Response)
def evidence_jpg(alarm_id: Id, db: DB, _: Reader) -> Response:
    """The evidence frame with the boundary, the box, the class and the relation drawn."""
    return Response(evidence.render(db, alarm_id), media_type="image/jpeg")


@router.get("/stats/alarms")
def alarm_stats(
    db: DB, _: Reader, days: Annotated[int, Query(ge=1, le=366)] = 30
) -> dict[str, Any]:
    """Alarms opened per mine per UTC day."""
    return alarm_service.stats_per_day(db, days)
