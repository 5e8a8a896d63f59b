"""Alarms: list, detail, workflow, evidence, exports and statistics."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import Field

from app.api.deps import DB, Operator, Reader, get_settings
from app.api.params import ID_MAX, AckIn, Bound, Id, IdQ, Paging, ResolveIn, UndoIn
from app.api.schemas import AlarmAuditOut, AlarmOut, DetectionOut, Out
from app.rules.kinds import AlarmKindName, AlarmStatusName, DispositionName, RelationName
from app.services import alarm_page, alarm_sheet, evidence
from app.services import alarms as alarm_service

router = APIRouter(tags=["alarms"])
Kind = AlarmKindName


class TrackPath(Out):
    """The positions of the alarm's track as a GeoJSON LineString, with their times."""

    type: Literal["LineString"]
    coordinates: list[list[float]] = Field(description="[longitude, latitude] per position")
    times: list[str] = Field(description="ISO 8601 capture time per position")


class AlarmMineFacts(Out):
    """The alarm's mine and its licence, as the alarm page shows them."""

    id: int
    name: str
    licence_no: str
    valid_from: date | None
    valid_to: date | None
    licence_valid_today: bool = Field(description="on the server's date")
    licence_valid_at_opening: bool = Field(description="on the (UTC) day the alarm opened")
    crs: str = Field(description="the CRS the licensed area was given in")
    licensed_area: dict[str, Any] = Field(description="WGS84 GeoJSON ([lon, lat])")
    warning_band_m: float
    min_elevation_m: float | None = Field(default=None, description="the licence's floor")
    max_elevation_m: float | None = Field(default=None, description="the licence's ceiling")
    vertical_datum: str | None = None
    vertical_datum_note: str | None = None
    part_elevations: list[dict[str, float | None] | None] | None = Field(
        default=None, description="per polygon part: null or its own range"
    )


class AlarmZoneFacts(Out):
    """The restricted zone of a restricted_zone alarm."""

    id: int
    name: str
    area: dict[str, Any] = Field(description="WGS84 GeoJSON ([lon, lat])")


class AlarmCameraFacts(Out):
    """The camera that saw the alarm."""

    id: int
    name: str
    latitude: float
    longitude: float
    dem_id: int


class HillshadeLayer(Out):
    """The offline hillshade of the camera's DEM, to lay under the mini map."""

    dem_id: int
    url: str
    bounds_wgs84: list[float] = Field(description="[west, south, east, north] degrees")


class LicencePosition(Out):
    """The alarm's position in the licence's own CRS, by the transformation the licence
    was imported with."""

    crs: str
    x: float = Field(description="easting (or longitude)")
    y: float = Field(description="northing (or latitude)")
    unit: str = Field(description="unit of x and y, e.g. metre or degree")
    transformation: str | None = Field(description="the datum transformation used")
    accuracy_m: float | None


class EvidenceCrop(Out):
    """Where the zoomed crop of the machine comes from and how large it is."""

    url: str
    source_box: list[int] = Field(description="[x0, y0, x1, y1) frame pixels cropped")
    width: int = Field(description="of the crop picture, pixels")
    height: int
    detection_id: int = Field(description="the detection whose box is cropped (the opening one)")


class CameraEvidence(Out):
    """One camera's evidence of the alarm (each camera of its camera_ids)."""

    camera_id: int
    camera_name: str | None
    own: bool = Field(description="the alarm's own camera (its evidence_url)")
    url: str | None = Field(description="the annotated picture; null: no frame of it kept")
    frame_id: str | None
    captured_at: datetime | None = Field(description="of the frame")
    detection_id: int | None = Field(description="the detection whose box is drawn")


class AlarmDetail(Out):
    """An alarm with its detections, track path and audit trail, and what the alarm page
    shows beside them."""

    alarm: AlarmOut
    detections: list[DetectionOut]
    track_path: TrackPath
    audit: list[AlarmAuditOut]
    evidence_url: str | None
    camera_evidence: list[CameraEvidence] = Field(
        description="every camera's evidence, the alarm's own camera first"
    )
    mine: AlarmMineFacts | None
    zone: AlarmZoneFacts | None
    camera: AlarmCameraFacts | None
    hillshade: HillshadeLayer | None
    position_in_licence_crs: LicencePosition | None
    ongoing: bool = Field(description="the episode has not ended")
    duration_s: float = Field(description="first seen to last seen (or end)")
    opening_detection_id: int | None
    boundary_distance_m: float | None = Field(
        description="the opening detection's signed distance to the licence boundary: "
        "positive outside the licensed area, negative inside it"
    )
    last_boundary_distance_m: float | None = Field(description="the same, newest detection")
    evidence_crop: EvidenceCrop | None
    sheet_url: str = Field(description="the printable evidence sheet (HTML)")
    export_url: str = Field(description="this answer as a JSON download")
    replay_url: str


class ReplayFrame(Out):
    """A stored frame of a replay step."""

    frame_id: str
    url: str
    captured_at: datetime
    width: int
    height: int
    source: Literal["reported", "nearest"] = Field(
        description="sent with the detection, or the camera's nearest frame at the same PTZ"
    )
    is_evidence: bool


class ReplayStep(Out):
    """One detection of the episode, with its frame if one is still stored."""

    detection_id: int
    captured_at: datetime
    cls: str = Field(validation_alias="class", serialization_alias="class")
    bbox: list[float]
    relation: RelationName
    boundary_distance_m: float | None
    latitude: float | None
    longitude: float | None
    frame: ReplayFrame | None = Field(description="null: no frame of that moment is kept")


class AlarmReplay(Out):
    """The episode's detections in time order, for scrubbing through its frames."""

    alarm_id: int
    camera_id: int
    steps: list[ReplayStep]
    truncated: bool = Field(description="only the first steps are listed")
    frames_kept: int
    frames_missing: int
    frame_ttl_s: float = Field(description="frames other than evidence are deleted this old")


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
    track_id: int | None = Field(description="none for a camera_fault alarm")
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
    """Alarms opened per mine per day (in the site's zone, else UTC), zeros included."""

    days: list[date]
    time_zone: str = Field(description="the zone the days are counted in")
    series: list[MineSeries]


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
def get_alarm(alarm_id: Id, db: DB, _: Reader, request: Request) -> dict[str, Any]:
    """An alarm with its detections, track path and audit trail, its mine and licence,
    camera, hillshade, position in the licence's CRS, duration and boundary distances, and
    every camera's evidence."""
    return alarm_page.page(db, alarm_id, window_s=get_settings(request).evidence_window_s)


@router.get(
    "/alarms/{alarm_id}/export.json", response_model=AlarmDetail, response_model_by_alias=True
)
def export_alarm_json(
    alarm_id: Id, db: DB, _: Reader, response: Response, request: Request
) -> dict[str, Any]:
    """The alarm's detail answer as a file to keep (alarm-<id>.json)."""
    response.headers["Content-Disposition"] = f'attachment; filename="alarm-{alarm_id}.json"'
    return alarm_page.page(db, alarm_id, window_s=get_settings(request).evidence_window_s)


SheetLanguage = Literal["zh-CN", "en"]
# the sheet fetches nothing and runs nothing: its pictures are data: URIs
SHEET_CSP = (
    "default-src 'none'; img-src data:; style-src 'unsafe-inline'; base-uri 'none'; "
    "form-action 'none'; frame-ancestors 'self'"
)


@router.get(
    "/alarms/{alarm_id}/sheet.html",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {}}, "description": "a printable page"}},
)
def alarm_sheet_html(
    alarm_id: Id,
    db: DB,
    who: Reader,
    request: Request,
    lang: Annotated[
        SheetLanguage | None, Query(description="default: from Accept-Language, else en")
    ] = None,
    download: Annotated[bool, Query(description="as an attachment")] = False,
) -> HTMLResponse:
    """The alarm's evidence sheet: facts, evidence picture and crop (embedded), detections
    and audit trail, in the dashboard's words, with print CSS; self-contained."""
    if lang is None:
        accept = request.headers.get("accept-language", "").lower()
        lang = "zh-CN" if accept.startswith("zh") else "en"
    zone = get_settings(request).site_zone()
    html = alarm_sheet.render(db, alarm_id, lang, zone, who.actor)
    how = "attachment" if download else "inline"
    return HTMLResponse(
        html,
        headers={
            "Content-Security-Policy": SHEET_CSP,
            "X-Content-Type-Options": "nosniff",
            "Content-Disposition": f'{how}; filename="alarm-{alarm_id}-evidence.html"',
        },
    )


@router.get("/alarms/{alarm_id}/replay", response_model=AlarmReplay, response_model_by_alias=True)
def alarm_replay(alarm_id: Id, db: DB, _: Reader, request: Request) -> dict[str, Any]:
    """The episode's detections in time order with their boxes and the frame of each that
    is still stored (its picture at the frame's url)."""
    s = get_settings(request)
    return alarm_page.replay(db, alarm_id, s.evidence_window_s, s.frame_ttl_s)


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
def evidence_jpg(
    request: Request,
    alarm_id: Id,
    db: DB,
    _: Reader,
    camera_id: Annotated[
        int | None,
        Query(
            ge=1,
            le=ID_MAX,
            description="another of the alarm's cameras (its camera_ids): that camera's "
            "frame nearest the opening, with its box (default: the alarm's own evidence)",
        ),
    ] = None,
) -> Response:
    """The evidence frame with the boundary, the box, the class and the relation drawn;
    404 for a camera that is not one of the alarm's or has no frame kept near it."""
    s = get_settings(request)
    jpeg = evidence.render(db, alarm_id, s.site_zone(), camera_id, s.evidence_window_s)
    return Response(jpeg, media_type="image/jpeg")


@router.get(
    "/alarms/{alarm_id}/evidence-crop.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "the machine, enlarged"}},
)
def evidence_crop_jpg(alarm_id: Id, db: DB, _: Reader) -> Response:
    """The machine in the evidence frame: the opening detection's box with margin, enlarged
    to at least 480 px wide (bicubic), with the boundary and the box drawn."""
    return Response(
        evidence.crop(db, alarm_id),
        media_type="image/jpeg",
        headers={"Cache-Control": "private, max-age=300"},
    )


@router.get("/stats/alarms", response_model=AlarmStats)
def alarm_stats(
    request: Request, db: DB, _: Reader, days: Annotated[int, Query(ge=1, le=366)] = 30
) -> dict[str, Any]:
    """Alarms opened per mine per day of the site's zone (PITWATCH_SITE_TIMEZONE, else UTC)."""
    return alarm_service.stats_per_day(db, days, zone=get_settings(request).site_zone())
