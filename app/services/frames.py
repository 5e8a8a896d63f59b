"""Camera frames: store, expire, find the one nearest a detection, serve."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import Select, and_, delete, select
from sqlalchemy.orm import Session

from app.db.frame_models import Frame
from app.db.lookup import get_or_404
from app.db.models import Camera
from app.errors import InvalidError, NotFoundError
from app.geo import images
from app.geo.errors import GeoError
from app.rules.kinds import EventType
from app.services import events, reference_views
from app.services.calibrations import active_calibration
from app.services.cameras import mark_active
from app.services.ptz import native as native_ptz


def store_frame(
    session: Session,
    cam: Camera,
    jpeg: bytes,
    ptz: dict[str, Any],
    captured_at: datetime,
    ttl_s: float,
    max_future_s: float,
    max_pixels: int,
) -> Frame:
    """Check the frame's time and JPEG (its header before decoding), store it, expire old
    frames (by server receive time), announce it."""
    now = datetime.now(UTC)
    moving = bool(ptz.get("moving", False))
    cal = active_calibration(session, cam.id)
    if ptz.get("space", "native") == "native" and not ptz["zoom"] > 0:
        raise InvalidError("zoom must be positive for a native reading", ["body", "zoom"])
    native, raw = native_ptz(cal, ptz, ("body",))
    if captured_at > now + timedelta(seconds=max_future_s):
        raise InvalidError(
            f"captured_at is more than {max_future_s:g} s in the future", ["body", "captured_at"]
        )
    try:
        head = images.read_header(jpeg, "file")
        if head.format != "jpeg":
            raise GeoError("the file is not a JPEG", "file")
        images.check_pixels(head, max_pixels, "file")
        if (head.width, head.height) != (cam.image_width, cam.image_height):
            raise GeoError(_size_msg(head.width, head.height, cam), "file")
        img = images.decode(jpeg, max_pixels, "file", ("jpeg",))
    except GeoError as exc:
        raise InvalidError(exc.message, ["body", "file"]) from exc
    h, w = img.shape
    if (w, h) != (cam.image_width, cam.image_height):  # e.g. an EXIF rotation
        raise InvalidError(_size_msg(w, h, cam), ["body", "file"])
    frame = Frame(
        id=uuid.uuid4().hex,
        camera_id=cam.id,
        captured_at=captured_at,
        pan=native["pan"],
        tilt=native["tilt"],
        zoom=native["zoom"],
        ptz_raw=raw,
        moving=moving,
        width=w,
        height=h,
        bytes=len(jpeg),
        jpeg=jpeg,
        created_at=now,
    )
    session.add(frame)
    mark_active(cam)
    session.flush()
    expire_frames(session, cam.id, now - timedelta(seconds=ttl_s), now, max_future_s)
    events.publish(
        session,
        EventType.CAMERA_FRAME.value,
        {
            "camera_id": cam.id,
            "frame_id": frame.id,
            "captured_at": captured_at.isoformat(),
            "ptz": native,
            "moving": moving,
        },
    )
    if not moving and cal is not None:
        reference_views.auto_capture(session, cam, cal, frame, img)
    return frame


def _size_msg(w: int, h: int, cam: Camera) -> str:
    """Why a frame of this size does not fit the camera."""
    return f"the frame is {w}x{h} but the camera is {cam.image_width}x{cam.image_height}"


def _newest(camera_id: int, now: datetime, max_future_s: float) -> Select[tuple[Frame]]:
    """The camera's frames newest first by capture time, ignoring any dated further ahead
    of the server's clock than a frame may be (so a bad client clock cannot pin "latest")."""
    return (
        select(Frame)
        .where(
            Frame.camera_id == camera_id,
            Frame.captured_at <= now + timedelta(seconds=max_future_s),
        )
        .order_by(Frame.captured_at.desc(), Frame.created_at.desc())
    )


def expire_frames(
    session: Session, camera_id: int, before: datetime, now: datetime, max_future_s: float
) -> int:
    """Delete a camera's frames received (server time) before `before`, except evidence and
    the latest."""
    latest = session.scalar(
        _newest(camera_id, now, max_future_s).with_only_columns(Frame.id).limit(1)
    )
    cond = and_(
        Frame.camera_id == camera_id, Frame.created_at < before, Frame.is_evidence.is_(False)
    )
    if latest is not None:
        cond = and_(cond, Frame.id != latest)
    return int(session.execute(delete(Frame).where(cond)).rowcount or 0)


def nearest_frame(session: Session, camera_id: int, t: datetime, window_s: float) -> Frame | None:
    """The camera's frame captured nearest t, within the window."""
    lo, hi = t - timedelta(seconds=window_s), t + timedelta(seconds=window_s)
    rows = session.scalars(
        select(Frame).where(Frame.camera_id == camera_id, Frame.captured_at.between(lo, hi))
    ).all()
    return min(rows, key=lambda f: abs((f.captured_at - t).total_seconds()), default=None)


def get_frame(session: Session, frame_id: str) -> Frame:
    """One frame or 404."""
    return get_or_404(session, Frame, frame_id, "frame")


def latest_frame(
    session: Session, camera_id: int, max_future_s: float, still: bool = False
) -> Frame:
    """The newest frame of a camera (by capture time, bounded by the server's clock; with
    `still`, the newest taken while the head was not moving) or 404."""
    q = _newest(camera_id, datetime.now(UTC), max_future_s)
    if still:
        q = q.where(Frame.moving.is_(False))
    f = session.scalar(q.limit(1))
    if f is None:
        raise NotFoundError(f"camera {camera_id} has no {'still ' if still else ''}frame yet")
    return f
