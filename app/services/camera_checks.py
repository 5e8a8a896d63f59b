"""One check of a camera from its newest still frame: image health (sharpness, brightness,
contrast, scene change against the reference view) and the pose error, measured by
registering the frame against a reference view of the same view (app/geo/registration.py)
or, with no reference, by matching the DEM skyline to the picture's sky edge."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Any

import cv2
import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.detection_models import Detection
from app.db.frame_models import Frame
from app.db.models import Camera, CameraCalibration
from app.db.pose_models import CameraCheck, ReferenceView
from app.geo import image_health, pose_error, registration, skyline_match
from app.geo.overlay import skyline
from app.services.calibrations import active_calibration, to_models
from app.services.reference_views import best_reference, model_at
from app.services.views import site_for

SAME_VIEW = 0.98  # a reference this close is "the same picture" for the scene-change test
RANGE_WINDOW = timedelta(days=1)  # detections whose median range converts degrees to metres


def _bgr(jpeg: bytes) -> np.ndarray | None:
    """A stored JPEG decoded (colour)."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    return img if img is not None and img.size else None


def newest_still(session: Session, camera_id: int, now: datetime) -> Frame | None:
    """The camera's newest frame of a head at rest (not dated in the future)."""
    return session.scalar(
        select(Frame)
        .where(
            Frame.camera_id == camera_id,
            Frame.moving.is_(False),
            Frame.captured_at <= now + timedelta(minutes=5),
        )
        .order_by(Frame.captured_at.desc(), Frame.created_at.desc())
        .limit(1)
    )


def median_range(
    session: Session, cam: Camera, cal: CameraCalibration | None, frame: Frame, now: datetime
) -> float | None:
    """The camera's median detection range (metres) over the last day; else the range of the
    picture's centre."""
    ranges = session.scalars(
        select(Detection.range_m)
        .where(
            Detection.camera_id == cam.id,
            Detection.range_m.is_not(None),
            Detection.captured_at >= now - RANGE_WINDOW,
        )
        .order_by(Detection.id.desc())
        .limit(500)
    ).all()
    if ranges:
        return float(np.median(np.array(ranges, float)))
    if cal is None:
        return None
    model = model_at(cam, cal, frame.pan, frame.tilt, frame.zoom)
    if model is None:
        return None
    res = site_for(session, cam, cal).cast(
        model.pixels_to_rays(np.array([[(cam.image_width - 1) / 2, (cam.image_height - 1) / 2]]))
    )
    d = float(res.distance[0])
    return d if math.isfinite(d) and d > 0 else None


def _pose_by_registration(
    cam: Camera, cal: CameraCalibration, ref: ReferenceView, frame: Frame, img: np.ndarray
) -> dict[str, Any]:
    """The pose error of a frame against a reference view (degrees), or why there is none."""
    ref_img = _bgr(ref.jpeg)
    a = model_at(cam, cal, ref.pan, ref.tilt, ref.zoom)
    b = model_at(cam, cal, frame.pan, frame.tilt, frame.zoom)
    if ref_img is None or a is None or b is None:
        return {"pose_method": "registration", "pose_ok": False, "pose_reason": "unreadable"}
    est = registration.estimate_rotation(ref_img, img, a.k, b.k, a.dist, b.dist)
    out: dict[str, Any] = {
        "pose_method": "registration",
        "reference_view_id": ref.id,
        "inliers": est.inliers,
        "details": {"matches": est.matches, "rms_px": _f(est.rms_px)},
    }
    if not est.ok:
        return {**out, "pose_ok": False, "pose_reason": est.reason}
    _, mount = to_models(cal)
    err = pose_error.pose_error(mount, (ref.pan, ref.tilt), (frame.pan, frame.tilt), est.r)
    return {
        **out,
        "pose_ok": True,
        "pose_reason": "",
        "pan_error_deg": err.pan_deg,
        "tilt_error_deg": err.tilt_deg,
        "roll_error_deg": err.roll_deg,
        "sigma_deg": est.sigma_deg,
        "details": {**out["details"], "residual_deg": _f(err.residual_deg)},
    }


def _pose_by_skyline(
    session: Session, cam: Camera, cal: CameraCalibration, frame: Frame, img: np.ndarray
) -> dict[str, Any]:
    """The azimuth and tilt error from the DEM skyline against the picture's sky edge."""
    model = model_at(cam, cal, frame.pan, frame.tilt, frame.zoom)
    if model is None:
        return {"pose_method": "skyline", "pose_ok": False, "pose_reason": "PTZ outside the model"}
    columns = max(64, cam.image_width // 4)
    predicted = np.array(
        skyline(site_for(session, cam, cal), model, columns=columns, steps=14), float
    )
    if len(predicted) < 16:
        return {"pose_method": "skyline", "pose_ok": False, "pose_reason": "no skyline in view"}
    # about the true vertical: the believed pose's rotation (its roll and lean)
    off = skyline_match.match_skyline(
        skyline_match.sky_edge(img), predicted, model.k, r_world=model.r
    )
    if off is None:
        return {"pose_method": "skyline", "pose_ok": False, "pose_reason": "no clear sky edge"}
    return {
        "pose_method": "skyline",
        "pose_ok": True,
        "pose_reason": "",
        "pan_error_deg": off.azimuth_deg,
        "tilt_error_deg": off.tilt_deg,
        "roll_error_deg": None,
        "sigma_deg": None,
        "details": {"rms_px": _f(off.rms_px), "columns": off.columns},
    }


def _f(x: float | None) -> float | None:
    """JSON-safe float."""
    return float(x) if x is not None and math.isfinite(x) else None


def magnitude(c: CameraCheck) -> float | None:
    """The largest axis error of a check (degrees), None when not measured."""
    vals = [abs(v) for v in (c.pan_error_deg, c.tilt_error_deg, c.roll_error_deg) if v is not None]
    return max(vals) if c.pose_ok and vals else None


def run_check(session: Session, camera_id: int, now: datetime | None = None) -> CameraCheck | None:
    """Check the camera's newest still frame (None when it has none); the row is added."""
    now = now or datetime.now(UTC)
    cam = session.get(Camera, camera_id)
    if cam is None:
        return None
    frame = newest_still(session, camera_id, now)
    img = _bgr(frame.jpeg) if frame is not None else None
    if frame is None or img is None:
        return None
    cal = active_calibration(session, camera_id)
    best = best_reference(session, cam, cal, frame.pan, frame.tilt, frame.zoom) if cal else None
    ref, share = best if best else (None, 0.0)
    same = _bgr(ref.jpeg) if ref is not None and share >= SAME_VIEW else None
    health = image_health.measure(img, reference=same)
    row: dict[str, Any] = {"pose_method": None, "pose_ok": False, "pose_reason": "no calibration"}
    if cal is not None and health.obscured:
        row = {"pose_method": None, "pose_ok": False, "pose_reason": "picture obscured"}
    elif cal is not None and ref is not None:
        row = _pose_by_registration(cam, cal, ref, frame, img)
    elif cal is not None:
        row = _pose_by_skyline(session, cam, cal, frame, img)
    check = CameraCheck(
        camera_id=camera_id,
        calibration_version=cal.version if cal else None,
        frame_id=frame.id,
        captured_at=frame.captured_at,
        checked_at=now,
        verdict=health.verdict,
        sharpness=float(health.sharpness),
        brightness=float(health.brightness),
        contrast=float(health.contrast),
        scene_change=_f(health.scene_change),
        **{k: v for k, v in row.items() if k != "details"},
        details={**row.get("details", {}), "health_reasons": list(health.reasons)},
    )
    err = magnitude(check)
    if err is not None:
        rng = median_range(session, cam, cal, frame, now)
        if rng is not None:
            dep = max(0.5, -to_models(cal)[1].angles(frame.pan, frame.tilt)[1]) if cal else 5.0
            check.error_m = _f(
                pose_error.metres_at(
                    pose_error.PoseError(
                        check.pan_error_deg or 0.0,
                        check.tilt_error_deg or 0.0,
                        check.roll_error_deg or 0.0,
                        0.0,
                    ),
                    rng,
                    dep,
                )
            )
            check.details = {**check.details, "range_m": rng}
    cam.checked_at = now
    session.add(check)
    session.flush()
    return check


def recent(session: Session, camera_id: int, limit: int) -> list[CameraCheck]:
    """The camera's latest checks, newest first."""
    return list(
        session.scalars(
            select(CameraCheck)
            .where(CameraCheck.camera_id == camera_id)
            .order_by(CameraCheck.checked_at.desc(), CameraCheck.id.desc())
            .limit(limit)
        )
    )


def frame_rate(session: Session, camera_id: int, now: datetime, window_s: float = 600) -> float:
    """Frames per minute received over the last window."""
    n = session.scalar(
        select(func.count(Frame.id)).where(
            Frame.camera_id == camera_id,
            Frame.created_at >= now - timedelta(seconds=window_s),
        )
    )
    return float(n or 0) * 60.0 / window_s
