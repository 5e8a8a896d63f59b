"""Calibration versions of a camera: add, list, activate; the newest is active."""

from __future__ import annotations

import math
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
    report_png: bytes | None = None,
) -> CameraCalibration:
    """Store a new version and make it the active one."""
    cam = get_camera(session, camera_id)
    data = {
        **data,
        "intrinsics": normalize_intrinsics(data["intrinsics"], cam.image_width, cam.image_height),
    }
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
        position=data.get("position"),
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


def get_version(session: Session, camera_id: int, version: int) -> CameraCalibration:
    """One version of a camera's calibration (404 when absent)."""
    cal = session.scalar(
        select(CameraCalibration).where(
            CameraCalibration.camera_id == camera_id, CameraCalibration.version == version
        )
    )
    if cal is None:
        get_camera(session, camera_id)
        raise NotFoundError(f"camera {camera_id} has no calibration version {version}")
    return cal


def activate(session: Session, camera_id: int, version: int, actor: str) -> CameraCalibration:
    """Make an older (or any) version the active one."""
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


def normalize_intrinsics(d: dict[str, Any], width: int, height: int) -> dict[str, Any]:
    """The stored form: a vendor's zoom -> field-of-view table becomes a zoom table of
    focal lengths (fx = (W/2)/tan(hfov/2); fy from vfov, else fx) centred on the image."""
    if d["model"] != "fov_table":
        return d
    stops = []
    for e in sorted(d["entries"], key=lambda e: e["zoom"]):
        fx = (width / 2) / math.tan(math.radians(e["hfov_deg"]) / 2)
        vfov = e.get("vfov_deg")
        fy = fx if vfov is None else (height / 2) / math.tan(math.radians(vfov) / 2)
        stops.append(
            {
                "zoom": e["zoom"],
                "fx": fx,
                "fy": fy,
                "cx": (width - 1) / 2,
                "cy": (height - 1) / 2,
                "dist": list(d.get("dist") or [0.0] * 5),
            }
        )
    return {"model": "zoom_table", "stops": stops}


def intrinsics_model(d: dict[str, Any]) -> Intrinsics:
    """The geo model of stored intrinsics."""
    if d["model"] == "linear_zoom":
        return Intrinsics.linear(
            d["fx1"], d["fy1"], d["cx"], d["cy"], tuple(d.get("dist") or (0, 0, 0, 0, 0))
        )
    return Intrinsics(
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
            for s in sorted(d["stops"], key=lambda s: s["zoom"])
        ),
    )


def to_models(cal: CameraCalibration) -> tuple[Intrinsics, Mount]:
    """Geo objects of a stored calibration."""
    return intrinsics_model(cal.intrinsics), Mount(**cal.mount)


def intrinsics_json(intr: Intrinsics) -> dict[str, Any]:
    """The stored form of an intrinsics model (the inverse of `to_models`)."""
    if intr.model == "linear_zoom":
        s = intr.stops[0]
        return {
            "model": "linear_zoom",
            "fx1": s.fx,
            "fy1": s.fy,
            "cx": s.cx,
            "cy": s.cy,
            "dist": list(s.dist),
        }
    return {
        "model": "zoom_table",
        "stops": [
            {"zoom": s.zoom, "fx": s.fx, "fy": s.fy, "cx": s.cx, "cy": s.cy, "dist": list(s.dist)}
            for s in intr.stops
        ],
    }


def settings_of(cal: CameraCalibration | None) -> dict[str, Any]:
    """The fields a new version inherits from the active one (defaults when there is none)."""
    if cal is None:
        return {
            "mount": {},
            "refraction_k": 0.13,
            "pixel_sigma_px": 1.0,
            "calibration_sigma_deg": 0.05,
            "position": None,
        }
    return {
        "intrinsics": cal.intrinsics,
        "mount": dict(cal.mount),
        "refraction_k": cal.refraction_k,
        "pixel_sigma_px": cal.pixel_sigma_px,
        "calibration_sigma_deg": cal.calibration_sigma_deg,
        "position": cal.position,
    }
