"""The equipment-template library: grey silhouettes of machines cut from the frames their
detections were reported on, which the motion detector matches its blobs against (issue 21).

A template is the detection's box with a small margin, in grey, stretched to the full grey
range (so a silhouette cut at dusk matches one cut at noon), at most MAX_SIDE_PX on its
long side, stored as a PNG."""

from __future__ import annotations

import math

import cv2
import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import audit
from app.db.detection_models import Detection, EquipmentTemplate
from app.db.frame_models import Frame
from app.db.lookup import delete_audited, get_or_404
from app.db.pagination import paginate
from app.errors import ConflictError, InvalidError
from app.geo import images
from app.geo.errors import GeoError
from app.services.frames import nearest_frame

MAX_TEMPLATES = 500  # a library past this is refused (409): matching cost grows with it
MARGIN_PX = 3  # frame pixels kept around the box on every side
MAX_SIDE_PX = 128  # the long side of a stored silhouette
PTZ_SAME = 1e-6  # a frame at another PTZ would put the box on something else
FIELD = ["body", "detection_id"]


def _same_ptz(f: Frame, d: Detection) -> bool:
    """Whether a frame was taken at the detection's PTZ (its box belongs on it)."""
    return all(
        abs(x - y) <= PTZ_SAME for x, y in ((f.pan, d.pan), (f.tilt, d.tilt), (f.zoom, d.zoom))
    )


def frame_of(session: Session, det: Detection, window_s: float) -> Frame:
    """The frame the detection was reported with, else the camera's frame nearest it within
    `window_s` at its PTZ; InvalidError naming detection_id when there is none."""
    frame = session.get(Frame, det.frame_id) if det.frame_id else None
    if frame is None:
        near = nearest_frame(session, det.camera_id, det.captured_at, window_s)
        frame = near if near is not None and _same_ptz(near, det) else None
    if frame is None:
        raise InvalidError(
            f"detection {det.id} has no frame: its frame_id is null and camera "
            f"{det.camera_id} kept no frame at its PTZ within {window_s:g} s of it",
            FIELD,
        )
    return frame


def crop_region(bbox: list[float], width: int, height: int) -> tuple[int, int, int, int]:
    """The box with MARGIN_PX on every side in whole frame pixels, [x0, y0, x1, y1) inside
    the frame; InvalidError when the box does not overlap the frame."""
    x1, y1, x2, y2 = (float(c) for c in bbox)
    x0 = max(0, math.floor(x1) - MARGIN_PX)
    y0 = max(0, math.floor(y1) - MARGIN_PX)
    xe = min(width, math.ceil(x2) + MARGIN_PX)
    ye = min(height, math.ceil(y2) + MARGIN_PX)
    if xe <= x0 or ye <= y0:
        raise InvalidError(f"the detection's box {bbox} lies outside its frame", FIELD)
    return x0, y0, xe, ye


def silhouette(grey: np.ndarray) -> np.ndarray:  # type: ignore[type-arg]
    """A grey crop stretched to 0..255 and shrunk (by area) to MAX_SIDE_PX on its long side."""
    h, w = grey.shape[:2]
    scale = min(1.0, MAX_SIDE_PX / max(w, h))
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    out = np.zeros_like(grey)
    cv2.normalize(grey, out, 0, 255, cv2.NORM_MINMAX)
    return out


def create(
    session: Session, detection_id: int, cls: str | None, actor: str, window_s: float
) -> EquipmentTemplate:
    """Cut a detection's silhouette from its frame into the library (as `cls`, else the
    detection's class); 404 unknown detection, 422 no frame, 409 a full library or a
    detection already in it under that class."""
    det = get_or_404(session, Detection, detection_id, "detection")
    cls = cls or det.cls
    dup = session.scalar(
        select(EquipmentTemplate.id).where(
            EquipmentTemplate.detection_id == det.id, EquipmentTemplate.cls == cls
        )
    )
    if dup is not None:
        raise ConflictError(f"detection {det.id} is already template {dup} as {cls!r}")
    count = session.scalar(select(func.count()).select_from(EquipmentTemplate)) or 0
    if count >= MAX_TEMPLATES:
        raise ConflictError(
            f"the template library is full ({MAX_TEMPLATES} templates): delete some first"
        )
    frame = frame_of(session, det, window_s)
    try:
        grey = images.decode(frame.jpeg, frame.width * frame.height, "file", ("jpeg",))
    except GeoError as exc:
        raise ConflictError(f"frame {frame.id} cannot be decoded: {exc.message}") from exc
    x0, y0, x1, y1 = crop_region(det.bbox, grey.shape[1], grey.shape[0])
    sil = silhouette(np.ascontiguousarray(grey[y0:y1, x0:x1]))
    ok, buf = cv2.imencode(".png", sil)
    if not ok:  # pragma: no cover - OpenCV encodes any 8-bit grey image
        raise ConflictError("the silhouette could not be encoded")
    row = EquipmentTemplate(
        cls=cls,
        png=buf.tobytes(),
        width=int(sil.shape[1]),
        height=int(sil.shape[0]),
        detection_id=det.id,
        created_by=actor,
    )
    try:
        with session.begin_nested():  # the same detection and class at once: one wins
            session.add(row)
            session.flush()
    except IntegrityError:
        raise ConflictError(f"detection {det.id} is already a template as {cls!r}") from None
    audit.record(
        session,
        actor,
        "template.create",
        "equipment_template",
        row.id,
        {"class": cls, "detection_id": det.id, "frame_id": frame.id, "crop": [x0, y0, x1, y1]},
    )
    return row


def listing(
    session: Session, cls: str | None, cursor: str | None, limit: int
) -> tuple[list[EquipmentTemplate], str | None]:
    """One page of the library in id order (of one class when given)."""
    stmt = select(EquipmentTemplate)
    if cls is not None:
        stmt = stmt.where(EquipmentTemplate.cls == cls)
    return paginate(session, stmt, EquipmentTemplate.id, cursor, limit)  # type: ignore[arg-type]


def get(session: Session, template_id: int) -> EquipmentTemplate:
    """One template or 404."""
    return get_or_404(session, EquipmentTemplate, template_id, "template")


def delete(session: Session, template_id: int, actor: str) -> None:
    """Remove a template from the library (audited)."""
    row = get(session, template_id)
    delete_audited(
        session,
        row,
        actor,
        "template.delete",
        "equipment_template",
        {"class": row.cls, "detection_id": row.detection_id},
    )
