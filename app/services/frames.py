"""Camera frames: store, expire, find the one nearest a detection, serve."""

from __future__ import annotations

import uuid
from datetime import datetime, timedelta

import cv2
import numpy as np
from sqlalchemy import and_, delete, select
from sqlalchemy.orm import Session

from app.db.ingest_models import Frame
from app.db.models import Camera
from app.errors import InvalidError, NotFoundError
from app.services import events
from app.services.cameras import mark_active


def store_frame(
    session: Session,
    cam: Camera,
    jpeg: bytes,
    ptz: dict[str, float],
    captured_at: datetime,
    ttl_s: float,
) -> Frame:
    """Check the JPEG matches the camera, store it, expire old frames, announce it."""
    if jpeg[:2] != b"\xff\xd8":
        raise InvalidError("the file is not a JPEG", ["body", "file"])
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InvalidError("the JPEG cannot be decoded", ["body", "file"])
    h, w = img.shape
    if (w, h) != (cam.image_width, cam.image_height):
        raise InvalidError(
            f"the frame is {w}x{h} but the camera is {cam.image_width}x{cam.image_height}",
            ["body", "file"],
        )
    frame = Frame(
        id=uuid.uuid4().hex,
        camera_id=cam.id,
        captured_at=captured_at,
        pan=ptz["pan"],
        tilt=ptz["tilt"],
        zoom=ptz["zoom"],
        width=w,
        height=h,
        bytes=len(jpeg),
        jpeg=jpeg,
    )
    session.add(frame)
    mark_active(cam)
    session.flush()
    expire_frames(session, cam.id, captured_at - timedelta(seconds=ttl_s))
    events.publish(
        session,
        "camera.frame",
        {
            "camera_id": cam.id,
            "frame_id": frame.id,
            "captured_at": captured_at.isoformat(),
            "ptz": ptz,
        },
    )
    return frame


def expire_frames(session: Session, camera_id: int, before: datetime) -> int:
    """Delete a camera's frames captured before `before`, except evidence and the latest."""
    latest = session.scalar(
        select(Frame.id)
        .where(Frame.camera_id == camera_id)
        .order_by(Frame.captured_at.desc())
        .limit(1)
    )
    res = session.execute(
        delete(Frame).where(
            and_(
                Frame.camera_id == camera_id,
                Frame.captured_at < before,
                Frame.is_evidence.is_(False),
                Frame.id != latest,
            )
        )
    )
    return int(res.rowcount or 0)


def nearest_frame(session: Session, camera_id: int, t: datetime, window_s: float) -> Frame | None:
    """The camera's frame captured nearest t, within the window."""
    lo, hi = t - timedelta(seconds=window_s), t + timedelta(seconds=window_s)
    rows = session.scalars(
        select(Frame).where(Frame.camera_id == camera_id, Frame.captured_at.between(lo, hi))
    ).all()
    return min(rows, key=lambda f: abs((f.captured_at - t).total_seconds()), default=None)


def get_frame(session: Session, frame_id: str) -> Frame:
    """One frame or 404."""
    f = session.get(Frame, frame_id)
    if f is None:
        raise NotFoundError(f"no frame {frame_id}")
    return f


def latest_frame(session: Session, camera_id: int) -> Frame:
    """The newest frame of a camera or 404."""
    f = session.scalar(
        select(Frame)
        .where(Frame.camera_id == camera_id)
        .order_by(Frame.captured_at.desc())
        .limit(1)
    )
    if f is None:
        raise NotFoundError(f"camera {camera_id} has no frame yet")
    return f
