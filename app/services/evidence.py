"""The evidence picture of an alarm: its frame with the licence boundary, the box, the
class and the relation drawn on it (OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np
from sqlalchemy.orm import Session

from app.db.detection_models import Detection
from app.db.frame_models import Frame
from app.errors import ConflictError, NotFoundError
from app.geo import images
from app.geo.errors import GeoError
from app.rules.kinds import LABELS
from app.services.alarms import get_alarm
from app.services.views import overlay_items, view

COLORS = {  # BGR
    "licensed_area": (60, 200, 60),
    "restricted_zone": (40, 40, 230),
    "box": (0, 200, 255),
}


def _polylines(img: np.ndarray, items: list[dict]) -> None:  # type: ignore[type-arg]
    """Boundaries: solid where visible, dashed where terrain hides them."""
    for it in items:
        color = COLORS.get(it["kind"], (255, 255, 255))
        for line in it["polylines"]:
            pts = np.asarray(line["points"], float)
            for i in range(len(pts) - 1):
                a, b = (
                    tuple(int(round(c)) for c in pts[i]),
                    tuple(int(round(c)) for c in pts[i + 1]),
                )
                if line["visible"][i] and line["visible"][i + 1]:
                    cv2.line(img, a, b, color, 2, cv2.LINE_AA)
                elif i % 2 == 0:
                    cv2.line(img, a, b, color, 1, cv2.LINE_AA)


def render(session: Session, alarm_id: int) -> bytes:
    """JPEG of the alarm's evidence frame with its annotations."""
    a = get_alarm(session, alarm_id)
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
        _polylines(img, overlay_items(session, v))
    except ConflictError:
        pass  # the camera lost its calibration: the picture is still evidence
    if det is not None:
        x1, y1, x2, y2 = (int(round(c)) for c in det.bbox)
        cv2.rectangle(img, (x1, y1), (x2, y2), COLORS["box"], 2)
        dist = "" if det.distance_m is None else f" {det.distance_m:+.0f} m"
        label = f"{det.cls} {LABELS.get(det.relation, det.relation)}{dist}"
        scale = max(img.shape[1] / 1600, 0.5)
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        # the whole label stays in the picture, even for a box at its right edge
        org = (max(2, min(x1, img.shape[1] - tw - 4)), max(y1 - 6, th + 4))
        cv2.rectangle(
            img, (org[0] - 2, org[1] - th - 4), (org[0] + tw + 2, org[1] + 4), (0, 0, 0), -1
        )
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, COLORS["box"], 1, cv2.LINE_AA)
    stamp = f"alarm {a.id} {a.kind} {frame.captured_at.isoformat()}"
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
