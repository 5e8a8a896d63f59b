"""What the alarm page shows beside the alarm itself: the mine and its licence (valid today,
valid when the alarm opened), the restricted zone, the camera and the hillshade of its DEM,
the position in the licence's own CRS, the episode's duration and its signed distances to
the boundary, the zoomed crop's place in the frame; and the replay of the episode's
detections with the frames that are still stored."""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection
from app.db.frame_models import Frame
from app.db.models import Camera, Dem, Mine, RestrictedZone
from app.geo.crs import WGS84, parse_crs, transformer
from app.geo.datums import DatumLink
from app.geo.errors import GeoError
from app.rules import licences
from app.services import alarms as alarm_service
from app.services import mine_elevations
from app.services.evidence import camera_evidence, crop_box

REPLAY_LIMIT = 2000  # detections listed in a replay (an episode longer than that is cut)
PTZ_SAME = 1e-6  # a frame at another PTZ would put the boxes in the wrong place


def licence_position(mine: Mine, lon: float, lat: float) -> dict[str, Any] | None:
    """The point in the mine's stored CRS, by the very transformation its licence was
    imported with (x = easting or longitude, y = northing or latitude); None when neither
    the CRS nor its transformation can be rebuilt."""
    try:
        crs = parse_crs(mine.source_crs, "crs")
    except GeoError:
        crs = None  # a CRS stored by name only: its recorded pipeline still converts
    rec = mine.datum_transformation or {}
    try:
        if rec.get("pipeline"):
            link = DatumLink.from_record(crs or WGS84, rec)
            xs, ys = link.from_wgs84(lon, lat)
            x, y = float(xs), float(ys)
        elif crs is not None:
            x, y = (float(v) for v in transformer(WGS84, crs).transform(lon, lat))
        else:
            return None
    except GeoError:
        return None
    unit = "unknown"
    if crs is not None and crs.axis_info:
        unit = crs.axis_info[0].unit_name or "unknown"
    return {
        "crs": mine.source_crs,
        "x": x,
        "y": y,
        "unit": unit,
        "transformation": rec.get("description") or rec.get("method"),
        "accuracy_m": rec.get("accuracy_m"),
    }


def _mine(m: Mine, opened: date, today: date) -> dict[str, Any]:
    """The mine's fields the page shows."""
    return {
        "id": m.id,
        "name": m.name,
        "licence_no": m.licence_no,
        "valid_from": m.valid_from,
        "valid_to": m.valid_to,
        "licence_valid_today": licences.valid_on(m.valid_from, m.valid_to, today),
        "licence_valid_at_opening": licences.valid_on(m.valid_from, m.valid_to, opened),
        "crs": m.source_crs,
        "licensed_area": m.licensed_area,
        "warning_band_m": m.warning_band_m,
        **mine_elevations.answer(m),
    }


def facts(session: Session, a: Alarm, today: date | None = None) -> dict[str, Any]:
    """The page's facts of an alarm (see the module docstring)."""
    today = today or date.today()
    mine = session.get(Mine, a.mine_id) if a.mine_id is not None else None
    zone = session.get(RestrictedZone, a.zone_id) if a.zone_id is not None else None
    cam = session.get(Camera, a.camera_id)
    dem = session.get(Dem, cam.dem_id) if cam is not None else None
    opening = session.get(Detection, a.opening_detection_id) if a.opening_detection_id else None
    last = session.scalar(
        select(Detection)
        .where(Detection.alarm_id == a.id)
        .order_by(Detection.captured_at.desc(), Detection.id.desc())
        .limit(1)
    )
    frame = session.get(Frame, a.evidence_frame_id) if a.evidence_frame_id else None
    crop = None
    if frame is not None and opening is not None:
        box, size = crop_box(opening.bbox, frame.width, frame.height)
        crop = {
            "url": f"/api/v1/alarms/{a.id}/evidence-crop.jpg",
            "source_box": list(box),
            "width": size[0],
            "height": size[1],
            "detection_id": opening.id,
        }
    return {
        "mine": _mine(mine, a.opened_at.date(), today) if mine is not None else None,
        "zone": {"id": zone.id, "name": zone.name, "area": zone.area} if zone else None,
        "camera": {
            "id": cam.id,
            "name": cam.name,
            "latitude": cam.latitude,
            "longitude": cam.longitude,
            "dem_id": cam.dem_id,
        }
        if cam is not None
        else None,
        "hillshade": {
            "dem_id": dem.id,
            "url": f"/api/v1/dems/{dem.id}/hillshade.png",
            "bounds_wgs84": dem.bounds_wgs84,
        }
        if dem is not None
        else None,
        "position_in_licence_crs": licence_position(mine, a.longitude, a.latitude)
        if mine is not None
        else None,
        "ongoing": a.ended_at is None,
        "duration_s": ((a.ended_at or a.last_seen_at) - a.opened_at).total_seconds(),
        "opening_detection_id": opening.id if opening is not None else None,
        "boundary_distance_m": opening.distance_m if opening is not None else None,
        "last_boundary_distance_m": last.distance_m if last is not None else None,
        "evidence_crop": crop,
    }


def camera_views(session: Session, a: Alarm, window_s: float) -> list[dict[str, Any]]:
    """Every camera's evidence of the alarm, its own camera first: the picture's url (null
    when no frame of that camera is kept near the alarm), frame and detection."""
    ids = [a.camera_id, *(c for c in (a.camera_ids or []) if c != a.camera_id)]
    names = dict(session.execute(select(Camera.id, Camera.name).where(Camera.id.in_(ids))).all())
    base = f"/api/v1/alarms/{a.id}/evidence.jpg"
    out = []
    for cid in ids:
        if cid == a.camera_id:
            frame = session.get(Frame, a.evidence_frame_id) if a.evidence_frame_id else None
            det_id = a.opening_detection_id if frame is not None else None
            url = base
        else:
            frame, det = camera_evidence(session, a, cid, window_s)
            det_id = det.id if det is not None else None
            url = f"{base}?camera_id={cid}"
        out.append(
            {
                "camera_id": cid,
                "camera_name": names.get(cid),
                "own": cid == a.camera_id,
                "url": url if frame is not None else None,
                "frame_id": frame.id if frame is not None else None,
                "captured_at": frame.captured_at if frame is not None else None,
                "detection_id": det_id,
            }
        )
    return out


def page(
    session: Session, alarm_id: int, today: date | None = None, window_s: float = 30.0
) -> dict[str, Any]:
    """The alarm's detail (alarm, detections, track path, audit) with the page's facts and
    every camera's evidence (frames within `window_s` of their detection)."""
    d = alarm_service.detail(session, alarm_id)
    a = d["alarm"]
    return {
        **d,
        **facts(session, a, today),
        "camera_evidence": camera_views(session, a, window_s),
        "evidence_url": f"/api/v1/alarms/{a.id}/evidence.jpg" if a.evidence_frame_id else None,
        "sheet_url": f"/api/v1/alarms/{a.id}/sheet.html",
        "export_url": f"/api/v1/alarms/{a.id}/export.json",
        "replay_url": f"/api/v1/alarms/{a.id}/replay",
    }


def _same_ptz(f: Frame, d: Detection) -> bool:
    """Whether a frame was taken at the detection's PTZ."""
    return all(
        abs(x - y) <= PTZ_SAME for x, y in ((f.pan, d.pan), (f.tilt, d.tilt), (f.zoom, d.zoom))
    )


def replay(session: Session, alarm_id: int, window_s: float, frame_ttl_s: float) -> dict[str, Any]:
    """The alarm's detections in time order, each with the stored frame it was reported
    with, else the camera's frame nearest it (within `window_s`, at the same PTZ), else
    none (frames other than evidence are deleted after `frame_ttl_s`)."""
    a = alarm_service.get_alarm(session, alarm_id)
    dets = list(
        session.scalars(
            select(Detection)
            .where(Detection.alarm_id == a.id)
            .order_by(Detection.captured_at, Detection.id)
            .limit(REPLAY_LIMIT)
        )
    )
    frames: list[Frame] = []
    if dets:
        lo = dets[0].captured_at - timedelta(seconds=window_s)
        hi = dets[-1].captured_at + timedelta(seconds=window_s)
        frames = list(
            session.scalars(
                select(Frame)
                .where(Frame.camera_id == a.camera_id, Frame.captured_at.between(lo, hi))
                .order_by(Frame.captured_at)
            )
        )
    by_id = {f.id: f for f in frames}
    steps = []
    for d in dets:
        f, source = by_id.get(d.frame_id or ""), "reported"
        if f is None:
            near = [
                g
                for g in frames
                if _same_ptz(g, d)
                and abs((g.captured_at - d.captured_at).total_seconds()) <= window_s
            ]
            f = min(
                near,
                key=lambda g: abs((g.captured_at - d.captured_at).total_seconds()),
                default=None,
            )
            source = "nearest"
        steps.append(
            {
                "detection_id": d.id,
                "captured_at": d.captured_at,
                "class": d.cls,
                "bbox": d.bbox,
                "relation": d.relation,
                "boundary_distance_m": d.distance_m,
                "latitude": d.latitude,
                "longitude": d.longitude,
                "frame": None
                if f is None
                else {
                    "frame_id": f.id,
                    "url": f"/api/v1/frames/{f.id}.jpg",
                    "captured_at": f.captured_at,
                    "width": f.width,
                    "height": f.height,
                    "source": source,
                    "is_evidence": f.is_evidence,
                },
            }
        )
    kept = sum(1 for s in steps if s["frame"] is not None)
    return {
        "alarm_id": a.id,
        "camera_id": a.camera_id,
        "steps": steps,
        "truncated": len(dets) == REPLAY_LIMIT and a.detection_count > REPLAY_LIMIT,
        "frames_kept": kept,
        "frames_missing": len(steps) - kept,
        "frame_ttl_s": frame_ttl_s,
    }
