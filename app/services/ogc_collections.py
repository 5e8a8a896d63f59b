"""The OGC API collections: what each holds, its rows as WGS84 GeoJSON items, its CRS."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta
from typing import Any

from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.alarm_models import Alarm, Incident
from app.db.detection_models import Detection
from app.db.models import Camera, Mine, RestrictedZone
from app.errors import ServiceError
from app.geo import ogc_crs
from app.rules.kinds import AlarmStatus
from app.services import frames as frame_service
from app.services import mine_elevations, views
from app.services.alarms import EXPORT_FIELDS
from app.services.announce import incident_event
from app.services.mines import licence_valid_today
from app.services.ogc_points import PointTable, Prefilter

Time = datetime | date | None


@dataclass
class Item:
    """One feature before paging and reprojection."""

    id: int
    geometry: dict[str, Any] | None
    properties: dict[str, Any]
    start: Time = None
    end: Time = None
    source_crs: str | None = None  # the CRS label the row was imported in
    link: dict[str, Any] | None = None  # its stored DatumLink record


@dataclass(frozen=True)
class Spec:
    """One collection: title, description, geometry type and how to read it."""

    id: str
    title: str
    description: str
    geometry: str
    rows: Callable[[Session, Settings, int | None, Prefilter], Iterable[Item]]
    source_crs_of: Callable[[Session], list[str]] | None = None
    temporal: bool = True
    extent: bool = True  # cheap enough to read whole for the collection's extent
    points: PointTable | None = None  # a point table: paged, counted and bounded in SQL


def _iso(v: Any) -> Any:
    """Times and dates as ISO 8601 text."""
    return v.isoformat() if isinstance(v, datetime | date) else v


def _point(lon: float | None, lat: float | None) -> dict[str, Any] | None:
    """A GeoJSON Point, None without a position."""
    return None if lon is None or lat is None else {"type": "Point", "coordinates": [lon, lat]}


def _one(stmt: Select[Any], col: Any, fid: int | None) -> Select[Any]:
    """The statement for one id, or all in id order."""
    return stmt.where(col == fid) if fid is not None else stmt.order_by(col)


def mine_properties(m: Mine) -> dict[str, Any]:
    """A mine's attributes, those of its /api/v1/mines answer (the id is the feature's)."""
    own = {k: _iso(getattr(m, k)) for k in ("name", "licence_no", "valid_from", "valid_to")}
    rest = ("area_m2", "warning_band_m", "cross_border_radius_m", "alarm_inertia")
    return {
        **own,
        "licence_valid_today": licence_valid_today(m),
        "crs": m.source_crs,
        "datum_transformation": m.datum_transformation,
        **{k: getattr(m, k) for k in (*rest, "alarm_min_dwell_s", "suspected_excavator_alarms")},
        **mine_elevations.answer(m),
        "created_at": _iso(m.created_at),
        "updated_at": _iso(m.updated_at),
    }


def _mines(s: Session, _: Settings, fid: int | None, pre: Prefilter) -> Iterable[Item]:
    for m in s.scalars(_one(select(Mine), Mine.id, fid)):
        yield Item(
            m.id,
            m.licensed_area,
            mine_properties(m),
            m.valid_from,
            m.valid_to,
            m.source_crs,
            m.datum_transformation,
        )


def _zones(s: Session, _: Settings, fid: int | None, pre: Prefilter) -> Iterable[Item]:
    for z in s.scalars(_one(select(RestrictedZone), RestrictedZone.id, fid)):
        props = {
            "name": z.name,
            "description": z.description,
            "crs": z.source_crs,
            "area_m2": z.area_m2,
            "created_at": _iso(z.created_at),
            "updated_at": _iso(z.updated_at),
        }
        yield Item(z.id, z.area, props, None, None, z.source_crs, z.datum_transformation)


CAMERA_FIELDS = ("name", "latitude", "longitude", "height_m", "mast_height_m", "ground_height_m")


def _camera(c: Camera) -> Item:
    props = {k: getattr(c, k) for k in CAMERA_FIELDS}
    props |= {
        "dem_id": c.dem_id,
        "max_range_m": c.max_range_m,
        "mine_ids": sorted(m.id for m in c.mines),
        "last_activity_at": _iso(c.last_activity_at),
        "pose_error_deg": c.pose_error_deg,
    }
    return Item(c.id, _point(c.longitude, c.latitude), props)


CAMERAS = PointTable(Camera, Camera.longitude, Camera.latitude, lambda _: [], _camera)


def _footprints(s: Session, settings: Settings, fid: int | None, pre: Prefilter) -> Iterable[Item]:
    """Each camera's ground footprint at its latest frame's PTZ (cameras with no frame or
    no calibration have none)."""
    for c in s.scalars(_one(select(Camera), Camera.id, fid)):
        try:
            f = frame_service.latest_frame(s, c.id, settings.max_future_s)
            feature = views.footprint_geojson(views.view(s, c.id, f.pan, f.tilt, f.zoom))
        except ServiceError:
            continue
        geom = feature["geometry"]
        if not geom.get("coordinates"):
            continue  # the frame sees only sky
        props = {"camera_id": c.id, "camera_name": c.name, **feature["properties"]}
        props |= {"pan": f.pan, "tilt": f.tilt, "zoom": f.zoom, "captured_at": _iso(f.captured_at)}
        yield Item(c.id, geom, props, f.captured_at, f.captured_at)


def _unresolved(col: Any) -> Any:
    """Not resolved: open or acknowledged."""
    return col != AlarmStatus.RESOLVED.value


def _incident(inc: Incident) -> Item:
    props = {k: v for k, v in incident_event(inc).items() if k != "id"}
    return Item(inc.id, _point(inc.longitude, inc.latitude), props, inc.opened_at, inc.ended_at)


INCIDENTS = PointTable(
    Incident,
    Incident.longitude,
    Incident.latitude,
    lambda _: [_unresolved(Incident.status)],
    _incident,
    Incident.opened_at,
    Incident.ended_at,
)


def _alarm(a: Alarm) -> Item:
    props = {
        k: _iso(getattr(a, k)) for k in EXPORT_FIELDS if k not in ("id", "latitude", "longitude")
    }
    return Item(a.id, _point(a.longitude, a.latitude), props, a.opened_at, a.ended_at)


ALARMS = PointTable(
    Alarm,
    Alarm.longitude,
    Alarm.latitude,
    lambda _: [_unresolved(Alarm.status)],
    _alarm,
    Alarm.opened_at,
    Alarm.ended_at,
)


DETECTION_FIELDS = (
    "camera_id",
    "confidence",
    "status",
    "relation",
    "mine_id",
    "zone_id",
    "p_outside",
    "height_m",
    "range_m",
    "track_id",
    "alarm_id",
    "site_track_id",
    "position_source",
    "plausibility",
)
# the physics' measured values, flat (GIS clients read no nested objects)
PHYSICS_FIELDS = ("width_m", "height_m", "speed_mps", "reason", "hint")


def _recent(settings: Settings) -> list[Any]:
    """Located detections of the last ogc_detection_days days."""
    since = datetime.now(UTC) - timedelta(days=settings.ogc_detection_days)
    return [Detection.captured_at >= since, Detection.latitude.is_not(None)]


def _detection(d: Detection) -> Item:
    props = {"class": d.cls, "captured_at": _iso(d.captured_at)}
    props |= {k: getattr(d, k) for k in DETECTION_FIELDS}
    props["boundary_distance_m"] = d.distance_m
    phys = d.physics if isinstance(d.physics, dict) else {}
    props |= {f"physics_{k}": phys.get(k) for k in PHYSICS_FIELDS}
    return Item(d.id, _point(d.longitude, d.latitude), props, d.captured_at, d.captured_at)


DETECTIONS = PointTable(
    Detection, Detection.longitude, Detection.latitude, _recent, _detection, Detection.captured_at
)


def _source_crs(model: Any) -> Callable[[Session], list[str]]:
    """The distinct CRS labels the rows of `model` were imported in."""

    def read(s: Session) -> list[str]:
        return sorted({c for c in s.scalars(select(model.source_crs).distinct()) if c})

    return read


SPECS: dict[str, Spec] = {
    s.id: s
    for s in (
        Spec(
            "mines",
            "Licensed mines",
            "Licence boundaries with validity and elevation limits (开采标高)",
            "polygon",
            _mines,
            _source_crs(Mine),
        ),
        Spec(
            "zones",
            "Restricted zones",
            "Areas no equipment may enter",
            "polygon",
            _zones,
            _source_crs(RestrictedZone),
            temporal=False,
        ),
        Spec(
            "cameras",
            "Cameras",
            "Tower cameras at their positions",
            "point",
            CAMERAS.rows,
            temporal=False,
            points=CAMERAS,
        ),
        Spec(
            "camera_footprints",
            "Camera footprints",
            "The ground each camera sees at its latest frame's pan/tilt/zoom",
            "polygon",
            _footprints,
            extent=False,
        ),
        Spec(
            "incidents",
            "Open incidents",
            "Unresolved incidents at their position",
            "point",
            INCIDENTS.rows,
            points=INCIDENTS,
        ),
        Spec(
            "alarms",
            "Open alarms",
            "Unresolved alarms at their position",
            "point",
            ALARMS.rows,
            points=ALARMS,
        ),
        Spec(
            "detections",
            "Recent detections",
            "Located detections of the last PITWATCH_OGC_DETECTION_DAYS days",
            "point",
            DETECTIONS.rows,
            extent=False,
            points=DETECTIONS,
        ),
    )
}


def crs_list(s: Session, spec: Spec) -> list[str]:
    """CRS84 first, EPSG:4326, then the CRS the rows were imported in (those with a code)."""
    out = [ogc_crs.CRS84, ogc_crs.WGS84_URI]
    if spec.source_crs_of is not None:
        for label in spec.source_crs_of(s):
            uri = ogc_crs.uri_of(label)
            if uri and uri not in out:
                out.append(uri)
    return out
