"""Accepting a measured pose error: a new calibration version (method `registration`) with
the mount corrected by the registration's fit, its provenance the frames and the fit."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Camera, CameraCalibration
from app.db.pose_models import CameraCheck
from app.errors import ConflictError, NotFoundError
from app.geo import pose_error
from app.rules.kinds import EventType
from app.services import camera_json
from app.services.calibrations import active_calibration, add_calibration, to_models
from app.services.camera_checks import recent
from app.services.camera_health import announce_camera, camera_body, obscured_of, recover
from app.services.cameras import get_camera, lock_camera

CONFIDENT_INLIERS = 100  # an automatic correction needs this many inliers
CONFIDENT_SIGMA = 0.3  # and a sigma under this share of the threshold


def _check(
    session: Session, cam: Camera, cal: CameraCalibration, check_id: int | None
) -> CameraCheck:
    """The check to accept: the one named, else the newest registration of this version."""
    if check_id is not None:
        c = session.get(CameraCheck, check_id)
        if c is None or c.camera_id != cam.id:
            raise NotFoundError(f"camera {cam.id} has no check {check_id}")
    else:
        c = session.scalar(
            select(CameraCheck)
            .where(
                CameraCheck.camera_id == cam.id,
                CameraCheck.pose_ok.is_(True),
                CameraCheck.pose_method == "registration",
                CameraCheck.calibration_version == cal.version,
            )
            .order_by(CameraCheck.checked_at.desc())
            .limit(1)
        )
        if c is None:
            raise ConflictError(f"camera {cam.id} has no pose measurement to accept yet")
    if c.calibration_version != cal.version:
        raise ConflictError(
            f"check {c.id} measured calibration version {c.calibration_version}, "
            f"but version {cal.version} is active"
        )
    if not c.pose_ok or c.pan_error_deg is None or c.tilt_error_deg is None:
        raise ConflictError(f"check {c.id} has no pose measurement ({c.pose_reason})")
    return c


def accept(
    session: Session, camera_id: int, actor: str, check_id: int | None = None
) -> CameraCalibration:
    """A new active calibration version with the measured error taken out of the mount."""
    get_camera(session, camera_id)
    # one correction at a time per camera (an admin and the auto-correction at once)
    cam = lock_camera(session, camera_id)
    assert cam is not None
    cal = active_calibration(session, camera_id)
    if cal is None:
        raise ConflictError(f"camera {camera_id} has no calibration")
    c = _check(session, cam, cal, check_id)
    err = pose_error.PoseError(
        c.pan_error_deg or 0.0, c.tilt_error_deg or 0.0, c.roll_error_deg or 0.0, 0.0
    )
    _, mount = to_models(cal)
    data: dict[str, Any] = camera_json.columns(camera_json.load(cal))
    data["mount"] = camera_json.dump(pose_error.corrected(mount, err))
    provenance = {
        "corrects_version": cal.version,
        "check_id": c.id,
        "frame_id": c.frame_id,
        "reference_view_id": c.reference_view_id,
        "method": c.pose_method,
        "pose_error_deg": {
            "pan": c.pan_error_deg,
            "tilt": c.tilt_error_deg,
            "roll": c.roll_error_deg,
        },
        "sigma_deg": c.sigma_deg,
        "inliers": c.inliers,
        "accepted_by": actor,
    }
    new = add_calibration(session, camera_id, data, actor, "registration", provenance)
    cam.pose_error_deg = None
    still_bad = obscured_of(recent(session, camera_id, 4)) is not None
    if not still_bad and recover(session, cam, datetime.now(UTC)):
        announce_camera(
            session,
            cam,
            EventType.CAMERA_RECOVERED,
            camera_body(cam, c, corrected_by_version=new.version),
        )
    return new


def confident(c: CameraCheck, threshold_deg: float) -> bool:
    """Whether a measurement is sure enough to correct the calibration with no one looking."""
    return (
        c.pose_ok
        and c.pose_method == "registration"
        and (c.inliers or 0) >= CONFIDENT_INLIERS
        and c.sigma_deg is not None
        and c.sigma_deg <= CONFIDENT_SIGMA * threshold_deg
    )
