"""Calibration versions of a camera: add, list, activate; the newest is active."""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.db import audit
from app.db.models import CameraCalibration
from app.errors import NotFoundError
from app.geo.camera import Intrinsics, Mount, ZoomStop
from app.services.cameras import get_camera


def add_calibration(
    session: Session,
    camera_id: int,
    data: dict[str, Any],
    actor: str,
    method: str = "manual",
    provenance: dict[str, Any] | None = None,
) -> CameraCalibration:
    """Store a new version and make it the active one."""
    get_camera(session, camera_id)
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
        intrinsics=data["intrinsics"],
        mount=data["mount"],
        refraction_k=data.get("refraction_k", 0.13),
        pixel_sigma_px=data.get("pixel_sigma_px", 1.0),
        calibration_sigma_deg=data.get("calibration_sigma_deg", 0.05),
        method=method,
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


def list_calibrations(session: Session, camera_id: int) -> list[CameraCalibration]:
    """All versions of a camera, newest first."""
    get_camera(session, camera_id)
    return list(
        session.scalars(
            select(CameraCalibration)
            .where(CameraCalibration.camera_id == camera_id)
            .order_by(CameraCalibration.version.desc())
        )
    )


def activate(session: Session, camera_id: int, version: int, actor: str) -> CameraCalibration:
    """Make an older (or any) version the active one."""
    cal = session.scalar(
        select(CameraCalibration).where(
            CameraCalibration.camera_id == camera_id, CameraCalibration.version == version
        )
    )
    if cal is None:
        raise NotFoundError(f"camera {camera_id} has no calibration version {version}")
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


def to_models(cal: CameraCalibration) -> tuple[Intrinsics, Mount]:
    """Geo objects of a stored calibration."""
    intr = cal.intrinsics
    if intr["model"] == "linear_zoom":
        model = Intrinsics.linear(
            intr["fx1"],
            intr["fy1"],
            intr["cx"],
            intr["cy"],
            tuple(intr.get("dist") or (0, 0, 0, 0, 0)),
        )
    else:
        model = Intrinsics(
            "zoom_table",
            tuple(
                ZoomStop(
                    s["zoom"],
                    s["fx"],
                    s["fy"],
                    s["cx"],
                    s["cy"],
                    tuple((list(s.get("dist") or []) + [0.0] * 5)[:5]),
                )  # type: ignore[arg-type]
                for s in sorted(intr["stops"], key=lambda s: s["zoom"])
            ),
        )
    return model, Mount(**cal.mount)
