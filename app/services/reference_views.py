"""Reference views: frames kept at known PTZ right after a calibration, what later frames
of the same view are registered against to measure the camera's pose error."""

from __future__ import annotations

import logging
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.frame_models import Frame
from app.db.models import Camera, CameraCalibration
from app.db.pose_models import ReferenceView
from app.errors import ConflictError, NotFoundError
from app.geo.camera import CameraModel
from app.geo.errors import GeoError
from app.geo.image_health import measure
from app.geo.view_overlap import overlap
from app.services.calibrations import active_calibration, to_models
from app.services.cameras import get_camera

log = logging.getLogger(__name__)
MIN_OVERLAP = 0.5  # a frame is "within the same view" as a reference it overlaps this much
# a frame taken longer than this before the calibration (a queue flushed late) is not a
# picture of the calibrated pose
BEFORE_CALIBRATION = timedelta(hours=2)
MAX_AUTO = 50  # automatic reference views kept per calibration version (one per preset)


def model_at(cam: Camera, cal: CameraCalibration, pan: float, tilt: float, zoom: float) -> Any:
    """The camera model of a calibration at a PTZ (None when the PTZ is outside it or the
    version cannot be read)."""
    try:
        intr, mount = to_models(cal)
        return CameraModel.at_ptz(intr, mount, pan, tilt, zoom, cam.image_width, cam.image_height)
    except (GeoError, ConflictError):
        return None


def best_reference(
    session: Session, cam: Camera, cal: CameraCalibration, pan: float, tilt: float, zoom: float
) -> tuple[ReferenceView, float] | None:
    """The calibration's reference view that overlaps a PTZ the most (at least MIN_OVERLAP)."""
    here = model_at(cam, cal, pan, tilt, zoom)
    if here is None:
        return None
    best: tuple[ReferenceView, float] | None = None
    for ref in session.scalars(select(ReferenceView).where(ReferenceView.calibration_id == cal.id)):
        there = model_at(cam, cal, ref.pan, ref.tilt, ref.zoom)
        if there is None:
            continue
        share = overlap(there, here)
        if share >= MIN_OVERLAP and (best is None or share > best[1]):
            best = (ref, share)
    return best


def _from_frame(cal: CameraCalibration, frame: Frame, source: str, actor: str) -> ReferenceView:
    """A reference view copied from a stored frame."""
    return ReferenceView(
        camera_id=frame.camera_id,
        calibration_id=cal.id,
        source=source,
        frame_id=frame.id,
        captured_at=frame.captured_at,
        pan=frame.pan,
        tilt=frame.tilt,
        zoom=frame.zoom,
        width=frame.width,
        height=frame.height,
        jpeg=frame.jpeg,
        created_by=actor,
    )


def auto_capture(
    session: Session, cam: Camera, cal: CameraCalibration, frame: Frame, img: np.ndarray
) -> ReferenceView | None:
    """The first still frame of a view after a calibration becomes its reference view, if
    its picture is healthy and it was not taken long before the calibration or in the future.
    Never fails the upload: a problem here only means no reference view this time."""
    try:
        return _auto(session, cam, cal, frame, img)
    except Exception:  # the frame is stored either way
        log.exception("automatic reference view of frame %s failed", frame.id)
        return None


def _auto(
    session: Session, cam: Camera, cal: CameraCalibration, frame: Frame, img: np.ndarray
) -> ReferenceView | None:
    """auto_capture's work."""
    now = datetime.now(UTC)
    if not cal.created_at - BEFORE_CALIBRATION <= frame.captured_at <= now + timedelta(seconds=5):
        return None
    n = len(
        session.scalars(
            select(ReferenceView.id).where(
                ReferenceView.calibration_id == cal.id, ReferenceView.source == "auto"
            )
        ).all()
    )
    if n >= MAX_AUTO or model_at(cam, cal, frame.pan, frame.tilt, frame.zoom) is None:
        return None
    if best_reference(session, cam, cal, frame.pan, frame.tilt, frame.zoom) is not None:
        return None
    if measure(img).verdict != "ok":  # never a dark, foggy or blurred reference
        return None
    ref = _from_frame(cal, frame, "auto", "system")
    session.add(ref)
    session.flush()
    return ref


def capture(
    session: Session, camera_id: int, actor: str, frame_id: str | None = None
) -> ReferenceView:
    """A reference view from a frame (the camera's newest still frame when none is named)
    for the active calibration; 409 without a calibration or with a moving frame."""
    cam = get_camera(session, camera_id)
    cal = active_calibration(session, camera_id)
    if cal is None:
        raise ConflictError(f"camera {camera_id} has no calibration: calibrate it first")
    q = select(Frame).where(Frame.camera_id == camera_id)
    if frame_id is not None:
        frame = session.scalar(q.where(Frame.id == frame_id))
        if frame is None:
            raise NotFoundError(f"camera {camera_id} has no frame {frame_id}")
        if frame.moving:
            raise ConflictError(f"frame {frame_id} was taken while the head was moving")
    else:
        frame = session.scalar(
            q.where(Frame.moving.is_(False))
            .order_by(Frame.captured_at.desc(), Frame.created_at.desc())
            .limit(1)
        )
        if frame is None:
            raise ConflictError(f"camera {camera_id} has no still frame yet")
    if model_at(cam, cal, frame.pan, frame.tilt, frame.zoom) is None:
        raise ConflictError(f"frame {frame.id}'s PTZ is outside the calibration")
    ref = _from_frame(cal, frame, "manual", actor)
    session.add(ref)
    session.flush()
    audit.record(
        session, actor, "reference_view.create", "camera", camera_id, {"reference_view": ref.id}
    )
    return ref


def list_views(session: Session, camera_id: int) -> list[ReferenceView]:
    """The reference views of the camera's active calibration, newest first."""
    get_camera(session, camera_id)
    cal = active_calibration(session, camera_id)
    if cal is None:
        return []
    return list(
        session.scalars(
            select(ReferenceView)
            .where(ReferenceView.calibration_id == cal.id)
            .order_by(ReferenceView.id.desc())
        )
    )


def get_view(session: Session, camera_id: int, view_id: int) -> ReferenceView:
    """One reference view of a camera or 404."""
    ref = session.get(ReferenceView, view_id)
    if ref is None or ref.camera_id != camera_id:
        raise NotFoundError(f"camera {camera_id} has no reference view {view_id}")
    return ref


def delete_view(session: Session, camera_id: int, view_id: int, actor: str) -> None:
    """Forget a reference view (a frame that showed something passing, say)."""
    get_view(session, camera_id, view_id)
    session.execute(delete(ReferenceView).where(ReferenceView.id == view_id))
    audit.record(
        session, actor, "reference_view.delete", "camera", camera_id, {"reference_view": view_id}
    )
