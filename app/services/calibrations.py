"""Calibration versions of a camera: add, list, activate; the newest is active.

A version's camera model is stored as the JSON of app/geo/calibration.Calibration and
validated on read (app/services/camera_json.py): a stored version that no longer parses is
a 409 naming the camera, the version and the field.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.db import audit
from app.db.models import CameraCalibration
from app.errors import ConflictError, NotFoundError
from app.geo.calibration import Calibration
from app.geo.camera import Intrinsics, Mount
from app.services import camera_json
from app.services.cameras import get_camera


def add_calibration(
    session: Session,
    camera_id: int,
    data: dict[str, Any],
    actor: str,
    method: str = "manual",
    provenance: dict[str, Any] | None = None,
    report_png: bytes | None = None,
) -> CameraCalibration:
    """Store a new version (the JSON form of a Calibration; a field-of-view table becomes a
    zoom table for the camera's picture) and make it the active one."""
    cam = get_camera(session, camera_id)
    calib = camera_json.new_version(data, cam.image_width, cam.image_height)
    version = (
        session.scalar(
            select(func.max(CameraCalibration.version)).where(
                CameraCalibration.camera_id == camera_id
            )
        )
        or 0
    ) + 1
    session.execute(
        update(CameraCalibration)
        .where(CameraCalibration.camera_id == camera_id)
        .values(is_active=False)
    )
    cal = CameraCalibration(
        camera_id=camera_id,
        version=version,
        **camera_json.columns(calib),
        method=method,
        report_png=report_png,
        provenance=provenance or {},
        is_active=True,
        created_by=actor,
    )
    session.add(cal)
    session.flush()
    audit.record(
        session,
        actor,
        "calibration.create",
        "camera",
        camera_id,
        {"version": version, "method": method},
    )
    return cal


def answer(row: CameraCalibration) -> dict[str, Any]:
    """A stored version as answered: its own fields and its Calibration in the model's
    canonical JSON (409 when it no longer parses)."""
    cal = camera_json.load(row)
    return {
        "id": row.id,
        "camera_id": row.camera_id,
        "version": row.version,
        "is_active": row.is_active,
        **camera_json.columns(cal),
        "method": row.method,
        "provenance": row.provenance,
        "created_by": row.created_by,
        "created_at": row.created_at,
    }


def list_calibrations(
    session: Session, camera_id: int
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """All versions of a camera, newest first: (the readable ones as answered, the ones that
    no longer parse with why), so an operator can still see and activate a good one."""
    get_camera(session, camera_id)
    rows = session.scalars(
        select(CameraCalibration)
        .where(CameraCalibration.camera_id == camera_id)
        .order_by(CameraCalibration.version.desc())
    )
    readable: list[dict[str, Any]] = []
    unreadable: list[dict[str, Any]] = []
    for row in rows:
        try:
            readable.append(answer(row))
        except ConflictError as exc:
            bad = {"version": row.version, "is_active": row.is_active, "detail": exc.message}
            unreadable.append(bad)
    return readable, unreadable


def get_version(
    session: Session, camera_id: int, version: int, check: bool = True
) -> CameraCalibration:
    """One version of a camera's calibration (404 when absent; 409 when it no longer
    parses, unless `check` is false)."""
    cal = session.scalar(
        select(CameraCalibration).where(
            CameraCalibration.camera_id == camera_id, CameraCalibration.version == version
        )
    )
    if cal is None:
        get_camera(session, camera_id)
        raise NotFoundError(f"camera {camera_id} has no calibration version {version}")
    if check:
        camera_json.load(cal)
    return cal


def activate(session: Session, camera_id: int, version: int, actor: str) -> CameraCalibration:
    """Make an older (or any) version the active one (409 when it no longer parses)."""
    cal = get_version(session, camera_id, version)
    session.execute(
        update(CameraCalibration)
        .where(CameraCalibration.camera_id == camera_id)
        .values(is_active=False)
    )
    cal.is_active = True
    audit.record(session, actor, "calibration.activate", "camera", camera_id, {"version": version})
    return cal


def active_calibration(session: Session, camera_id: int) -> CameraCalibration | None:
    """The active version, or None when the camera is not calibrated."""
    return session.scalar(
        select(CameraCalibration).where(
            CameraCalibration.camera_id == camera_id, CameraCalibration.is_active.is_(True)
        )
    )


def camera_model(cal: CameraCalibration) -> Calibration:
    """The camera model of a stored version (409 when it no longer parses)."""
    return camera_json.load(cal)


def to_models(cal: CameraCalibration) -> tuple[Intrinsics, Mount]:
    """Geo intrinsics and mount of a stored version (409 when it no longer parses)."""
    c = camera_json.load(cal)
    return c.intrinsics, c.mount


def settings_of(cal: CameraCalibration | None) -> dict[str, Any]:
    """The JSON form of the version a new one starts from: the active one (409 when it no
    longer parses), else the defaults (no intrinsics)."""
    if cal is None:
        return camera_json.defaults(Calibration)
    return camera_json.columns(camera_json.load(cal))
