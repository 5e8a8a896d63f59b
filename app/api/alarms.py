"""Alarms: list, detail, workflow, evidence, exports and statistics."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse, Response
from pydantic import Field

from app.api.deps import DB, Operator, Reader, get_settings
from app.api.params import Bound, Id, IdQ, Paging
from app.api.schemas import DetectionOut, In, Out, Uncertainty
from app.rules.kinds import AlarmKindName, AlarmStatusName, DispositionName
from app.services import alarms as alarm_service
from app.services import evidence

router = APIRouter(tags=["alarms"])
Kind = AlarmKindName


class AlarmOut(Out):
    """An alarm episode."""

    id: int
    kind: AlarmKindName
    status: AlarmStatusName
    mine_id: int | None
    zone_id: int | None
    camera_id: int
    track_id: int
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


class TrackPath(Out):
    """The positions of the alarm's track as a GeoJSON LineString, with their times."""

    type: Literal["LineString"]
    coordinates: list[list[float]] = Field(description="[longitude, latitude] per position")
    times: list[str] = Field(description="ISO 8601 capture time per position")


class AlarmDetail(Out):
    """An alarm with its detections, track path and audit trail."""

    alarm: AlarmOut
    detections: list[DetectionOut]
    track_path: TrackPath
    audit: list[AlarmAuditOut]
    evidence_url: str | None


class AlarmList(Out):
    """One page of alarms."""

    items: list[AlarmOut]
    next_cursor: str | None


class PointGeometry(Out):
    """A GeoJSON Point."""

    type: Literal["Point"]
    coordinates: list[float] = Field(min_length=2, max_length=3, description="[lon, lat]")


class AlarmProperties(Out):
    """The exported fields of an alarm (its position is the feature's geometry)."""

    id: int
    kind: AlarmKindName
    status: AlarmStatusName
    mine_id: int | None
    zone_id: int | None
    camera_id: int
    track_id: int
    opened_at: datetime
    last_seen_at: datetime
    ended_at: datetime | None
    detection_count: int
    max_distance_outside_m: float | None
    acknowledged_by: str | None
    resolved_by: str | None
    disposition: DispositionName | None
    note: str


class AlarmFeature(Out):
    """One alarm as a GeoJSON Feature."""

    type: Literal["Feature"]
    id: int
    geometry: PointGeometry
    properties: AlarmProperties


class AlarmFeatureCollection(Out):
    """Alarms as a GeoJSON FeatureCollection."""

    type: Literal["FeatureCollection"]
    features: list[AlarmFeature]


class GeoJSONResponse(JSONResponse):
    """JSON sent as application/geo+json."""

    media_type = "application/geo+json"


class MineSeries(Out):
    """Alarms opened per day at one mine (null: not at a mine, e.g. illegal mining)."""

    mine_id: int | None
    counts: list[int] = Field(description="one count per day of `days`")
    total: int


class AlarmStats(Out):
    """Alarms opened per mine per UTC day, zeros included."""

    days: list[date]
    series: list[MineSeries]


class AckIn(In):
    """An acknowledgement."""

    note: str = Field(default="", max_length=4000)


class ResolveIn(In):
    """A resolution."""

    disposition: DispositionName
    note: str = Field(default="", max_length=4000)


class UndoIn(In):
    """An undo of a resolution."""

    note: str = Field(default="", max_length=4000)


def alarm_filter(
    status: Annotated[AlarmStatusName | None, Query()] = None,
    kind: Annotated[Kind | None, Query()] = None,
    mine_id: IdQ = None,
    camera_id: IdQ = None,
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


@router.get(
    "/alarms/export.csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}, "description": "one alarm per row"}},
)
def export_csv(db: DB, _: Reader, f: Filter) -> Response:
    """The filtered alarms as CSV."""
    return Response(
        alarm_service.export_csv(db, f),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": 'attachment; filename="alarms.csv"'},
    )


@router.get(
    "/alarms/export.geojson",
    response_model=AlarmFeatureCollection,
    response_class=GeoJSONResponse,
)
def export_geojson(db: DB, _: Reader, f: Filter) -> GeoJSONResponse:
    """The filtered alarms as a GeoJSON FeatureCollection."""
    # sent as built (FastAPI does not re-validate a Response; tests hold it to the model)
    return GeoJSONResponse(
        alarm_service.export_geojson(db, f),
        headers={"Content-Disposition": 'attachment; filename="alarms.geojson"'},
    )


@router.get("/alarms/{alarm_id}", response_model=AlarmDetail, response_model_by_alias=True)
def get_alarm(alarm_id: Id, db: DB, _: Reader) -> dict[str, Any]:
    """An alarm with its detections, track path and audit trail."""
    d = alarm_service.detail(db, alarm_id)
    url = f"/api/v1/alarms/{alarm_id}/evidence.jpg" if d["alarm"].evidence_frame_id else None
    return {**d, "evidence_url": url}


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


@router.post("/alarms/{alarm_id}/undo-resolve", response_model=AlarmOut)
def undo_resolve(
    alarm_id: Id, db: DB, who: Operator, request: Request, body: UndoIn | None = None
) -> Any:
    """Put back an alarm the caller resolved less than PITWATCH_RESOLVE_UNDO_S ago (default
    10 s) to open or acknowledged; 403 for another user's resolution, 409 after the window."""
    window = get_settings(request).resolve_undo_s
    note = body.note if body else ""
    a = alarm_service.undo_resolve(db, alarm_id, who.actor, window, note)
    db.commit()
    return a


@router.get(
    "/alarms/{alarm_id}/evidence.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "the annotated frame"}},
)
def evidence_jpg(alarm_id: Id, db: DB, _: Reader) -> Response:
    """The evidence frame with the boundary, the box, the class and the relation drawn."""
    return Response(evidence.render(db, alarm_id), media_type="image/jpeg")


@router.get("/stats/alarms", response_model=AlarmStats)
def alarm_stats(
    db: DB, _: Reader, days: Annotated[int, Query(ge=1, le=366)] = 30
) -> dict[str, Any]:
    """Alarms opened per mine per UTC day."""
    return alarm_service.stats_per_day(db, days)
