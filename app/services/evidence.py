"""The evidence picture of an alarm: its frame with the licence boundary, the box, the
class and the relation drawn on it (OpenCV); and its zoomed crop of the machine.

The text on it is language-neutral (the supervisors read Chinese, the detector classes and
wire codes are identifiers): class, relation code and signed distance in metres by the box;
alarm number, kind code and the capture time (ISO, with its offset, in the site's zone when
one is set) along the bottom."""

from __future__ import annotations

from datetime import UTC, date, datetime, tzinfo
from typing import Any

import cv2
import numpy as np
from sqlalchemy import and_, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection
from app.db.frame_models import Frame
from app.db.models import Mine
from app.errors import ConflictError, NotFoundError
from app.geo import images
from app.geo.antimeridian import joined_rings
from app.geo.errors import GeoError
from app.geo.overlay import polygon_overlay
from app.rules import licences
from app.services.alarms import get_alarm
from app.services.frames import nearest_frame
from app.services.views import View, overlay_items, view

COLORS = {  # BGR
    "licensed_area": (60, 200, 60),
    "licensed_area_expired": (177, 143, 255),  # the dashboard's --licence-expired (pink)
    "restricted_zone": (40, 40, 230),
    "floor_contour": (77, 192, 255),  # the dashboard's --overlay-floor_contour (amber)
    "box": (0, 200, 255),
}
PTZ_SAME = 1e-6  # a frame at another PTZ would put the box in the wrong place


def _items(session: Session, v: View, a: Alarm, day: date) -> list[dict]:  # type: ignore[type-arg]
    """The boundaries to draw: the camera's overlay, the alarm's own licence too when the
    camera does not watch it, a licence not valid on `day` in its own colour."""
    items = overlay_items(session, v)
    mine = session.get(Mine, a.mine_id) if a.mine_id is not None else None
    if mine is not None and not any(
        it["kind"] == "licensed_area" and it["id"] == mine.id for it in items
    ):
        lines = polygon_overlay(v.site, v.model, joined_rings(mine.licensed_area))
        items.append({"kind": "licensed_area", "id": mine.id, "polylines": lines})
    for it in items:
        m = session.get(Mine, it["id"]) if it["kind"] == "licensed_area" else None
        if m is not None and not licences.valid_on(m.valid_from, m.valid_to, day):
            it["kind"] = "licensed_area_expired"
    return items


def _polylines(
    img: np.ndarray,  # type: ignore[type-arg]
    items: list[dict],  # type: ignore[type-arg]
    origin: tuple[float, float] = (0.0, 0.0),
    scale: float = 1.0,
) -> None:
    """Boundaries: solid where visible, dashed where terrain hides them (frame pixels
    taken to the picture by `(p - origin + 0.5) * scale - 0.5`, for a zoomed crop)."""
    for it in items:
        color = COLORS.get(it["kind"], (255, 255, 255))
        for line in it["polylines"]:
            pts = np.asarray(line["points"], float)
            if len(pts):
                pts = (pts - np.asarray(origin) + 0.5) * scale - 0.5
            for i in range(len(pts) - 1):
                a, b = (
                    tuple(int(round(c)) for c in pts[i]),
                    tuple(int(round(c)) for c in pts[i + 1]),
                )
                if line["visible"][i] and line["visible"][i + 1]:
                    cv2.line(img, a, b, color, 2, cv2.LINE_AA)
                elif i % 2 == 0:
                    cv2.line(img, a, b, color, 1, cv2.LINE_AA)


def stamp_time(at: datetime, zone: tzinfo | None = None) -> str:
    """`2026-12-16 15:42:09 +08:00`: the time in `zone` (default UTC) with its offset."""
    local = at.astimezone(zone or UTC)
    off = local.strftime("%z") or "+0000"
    return f"{local:%Y-%m-%d %H:%M:%S} {off[:3]}:{off[3:5]}"


def _same_ptz(f: Frame, d: Detection) -> bool:
    """Whether a frame was taken at the detection's PTZ (its box belongs on it)."""
    return all(
        abs(x - y) <= PTZ_SAME for x, y in ((f.pan, d.pan), (f.tilt, d.tilt), (f.zoom, d.zoom))
    )


def _nearest_detection(session: Session, cond: Any, at: datetime) -> Detection | None:
    """The detection meeting `cond` captured nearest `at` (one before, one after, looked at)."""
    after = session.scalar(
        select(Detection)
        .where(cond, Detection.captured_at >= at)
        .order_by(Detection.captured_at, Detection.id)
        .limit(1)
    )
    before = session.scalar(
        select(Detection)
        .where(cond, Detection.captured_at < at)
        .order_by(Detection.captured_at.desc(), Detection.id.desc())
        .limit(1)
    )
    found = [d for d in (after, before) if d is not None]
    return min(found, key=lambda d: abs((d.captured_at - at).total_seconds()), default=None)


def camera_evidence(
    session: Session, a: Alarm, camera_id: int, window_s: float
) -> tuple[Frame | None, Detection | None]:
    """Another camera's evidence of a multi-camera alarm: its detection nearest the opening
    (linked to the alarm, else of the alarm's site track; one that came with its frame
    first) and that frame, else the camera's frame nearest the detection (nearest the
    opening without one) within `window_s`; the box only on a frame at the detection's PTZ.
    NotFoundError when the camera is not one of the alarm's."""
    if camera_id not in (a.camera_ids or [a.camera_id]):
        raise NotFoundError(f"camera {camera_id} did not see alarm {a.id}")
    mine = Detection.camera_id == camera_id
    links = [Detection.alarm_id == a.id]
    if a.site_track_id is not None:
        links.append(Detection.site_track_id == a.site_track_id)
    det = None
    for link in links:
        det = _nearest_detection(
            session, and_(mine, link, Detection.frame_id.is_not(None)), a.opened_at
        ) or _nearest_detection(session, and_(mine, link), a.opened_at)
        if det is not None:
            break
    frame = session.get(Frame, det.frame_id) if det is not None and det.frame_id else None
    at = det.captured_at if det is not None else a.opened_at
    frame = frame or nearest_frame(session, camera_id, at, window_s)
    if frame is None or det is None or not _same_ptz(frame, det):
        return frame, None
    return frame, det


def render(
    session: Session,
    alarm_id: int,
    zone: tzinfo | None = None,
    camera_id: int | None = None,
    window_s: float = 30.0,
) -> bytes:
    """JPEG of the alarm's evidence frame with its annotations (times in `zone`, else UTC);
    with `camera_id` another of its cameras' (`camera_evidence`, frames within `window_s`)."""
    a = get_alarm(session, alarm_id)
    if camera_id is not None and camera_id != a.camera_id:
        frame, det = camera_evidence(session, a, camera_id, window_s)
        if frame is None:
            raise NotFoundError(f"camera {camera_id} has no frame kept near alarm {alarm_id}")
    else:
        if a.evidence_frame_id is None:
            raise NotFoundError(f"alarm {alarm_id} has no evidence frame")
        frame = session.get(Frame, a.evidence_frame_id)
        det = session.get(Detection, a.opening_detection_id) if a.opening_detection_id else None
        if frame is None:
            raise NotFoundError(f"alarm {alarm_id} has no evidence frame")
    try:  # a stored frame declares the size it was checked at, or it is not drawn
        img = images.decode(
            frame.jpeg, frame.width * frame.height, "file", ("jpeg",), cv2.IMREAD_COLOR
        )
    except GeoError as exc:
        raise ConflictError(f"the evidence frame cannot be drawn: {exc.message}") from exc
    try:
        v = view(session, frame.camera_id, frame.pan, frame.tilt, frame.zoom)
        _polylines(img, _items(session, v, a, frame.captured_at.date()))
    except ConflictError:
        pass  # the camera lost its calibration: the picture is still evidence
    if det is not None:
        x1, y1, x2, y2 = (int(round(c)) for c in det.bbox)
        cv2.rectangle(img, (x1, y1), (x2, y2), COLORS["box"], 2)
        dist = "" if det.distance_m is None else f" {det.distance_m:+.0f} m"
        label = f"{det.cls} {det.relation}{dist}"
        scale = max(img.shape[1] / 1600, 0.5)
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        # the whole label stays in the picture, even for a box at its right edge
        org = (max(2, min(x1, img.shape[1] - tw - 4)), max(y1 - 6, th + 4))
        cv2.rectangle(
            img, (org[0] - 2, org[1] - th - 4), (org[0] + tw + 2, org[1] + 4), (0, 0, 0), -1
        )
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, COLORS["box"], 1, cv2.LINE_AA)
    cam = "" if frame.camera_id == a.camera_id else f" cam {frame.camera_id}"
    stamp = f"#{a.id} {a.kind}{cam} {stamp_time(frame.captured_at, zone)}"
    cv2.putText(
        img,
        stamp,
        (10, img.shape[0] - 12),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.6,
        (255, 255, 255),
        2,
        cv2.LINE_AA,
    )
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


# the zoomed crop: CROP_CONTEXT times the box (at least CROP_MIN_SOURCE_PX wide), 4:3,
# inside the frame, brought to CROP_MIN_WIDTH..CROP_MAX_WIDTH pixels wide
CROP_CONTEXT = 3.0
CROP_MIN_SOURCE_PX = 64
CROP_ASPECT = 4 / 3
CROP_MIN_WIDTH = 480
CROP_MAX_WIDTH = 960


def crop_box(
    bbox: list[float], width: int, height: int
) -> tuple[tuple[int, int, int, int], tuple[int, int]]:
    """The frame region of a box's crop, [x0, y0, x1, y1) in whole pixels, centred on the
    box unless the frame's edge is nearer, and the crop picture's (width, height)."""
    x1, y1, x2, y2 = (float(c) for c in bbox)
    bw, bh = max(x2 - x1, 1.0), max(y2 - y1, 1.0)
    cw = max(CROP_CONTEXT * bw, CROP_CONTEXT * bh * CROP_ASPECT, CROP_MIN_SOURCE_PX)
    cw = min(cw, width, height * CROP_ASPECT)
    w = max(1, int(round(cw)))
    h = max(1, min(height, int(round(w / CROP_ASPECT))))
    x0 = int(round((x1 + x2) / 2 - w / 2))
    y0 = int(round((y1 + y2) / 2 - h / 2))
    x0, y0 = min(max(x0, 0), width - w), min(max(y0, 0), height - h)
    out_w = min(max(w, CROP_MIN_WIDTH), CROP_MAX_WIDTH)
    return (x0, y0, x0 + w, y0 + h), (out_w, max(1, int(round(out_w * h / w))))


def crop(session: Session, alarm_id: int) -> bytes:
    """JPEG of the machine in the evidence frame: the opening detection's box with margin,
    enlarged (bicubic; reduced by area when the box is large), with the boundary and the
    box drawn at the enlarged scale."""
    a = get_alarm(session, alarm_id)
    frame = session.get(Frame, a.evidence_frame_id) if a.evidence_frame_id else None
    det = session.get(Detection, a.opening_detection_id) if a.opening_detection_id else None
    if frame is None or det is None:
        raise NotFoundError(f"alarm {alarm_id} has no evidence frame with its detection")
    try:
        img = images.decode(
            frame.jpeg, frame.width * frame.height, "file", ("jpeg",), cv2.IMREAD_COLOR
        )
    except GeoError as exc:
        raise ConflictError(f"the evidence frame cannot be drawn: {exc.message}") from exc
    (x0, y0, x1, y1), (w, h) = crop_box(det.bbox, img.shape[1], img.shape[0])
    scale = w / (x1 - x0)
    how = cv2.INTER_CUBIC if scale >= 1 else cv2.INTER_AREA
    out = np.ascontiguousarray(cv2.resize(img[y0:y1, x0:x1], (w, h), interpolation=how))
    try:
        v = view(session, frame.camera_id, frame.pan, frame.tilt, frame.zoom)
        _polylines(out, _items(session, v, a, frame.captured_at.date()), (x0, y0), scale)
    except ConflictError:
        pass  # no calibration: the crop is still evidence
    origin = (x0, y0, x0, y0)
    bx1, by1, bx2, by2 = (
        (c - o + 0.5) * scale - 0.5 for c, o in zip(det.bbox, origin, strict=True)
    )
    cv2.rectangle(
        out,
        (int(round(bx1)), int(round(by1))),
        (int(round(bx2)), int(round(by2))),
        COLORS["box"],
        2,
        cv2.LINE_AA,
    )
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 92])
    assert ok
    return buf.tobytes()
