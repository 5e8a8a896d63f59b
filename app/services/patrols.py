"""A camera's patrol: presets with dwell times that the detector side cycles through, and
how long after a "look there" move it waits before it returns to the patrol. Stored on the
camera; every change is queued as a `patrol` command so the detector picks it up."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.config import Settings
from app.errors import InvalidError
from app.geo.errors import GeoError
from app.services import commands
from app.services.calibrations import active_calibration
from app.services.cameras import get_camera
from app.services.ptz import mapping_of


def with_raw(session: Session, camera_id: int, patrol: dict[str, Any]) -> dict[str, Any]:
    """The patrol with each preset's head (ONVIF) values from the active calibration's
    mapping (`raw`: None where the mapping cannot express it)."""
    mapping = mapping_of(active_calibration(session, camera_id))
    presets = []
    for p in patrol.get("presets", []):
        try:
            rp, rt, rz = mapping.to_raw(p["pan"], p["tilt"], p["zoom"])
            raw: dict[str, float] | None = {"pan": rp, "tilt": rt, "zoom": rz}
        except (GeoError, ValueError):
            raw = None
        presets.append({**p, "raw": raw})
    return {**patrol, "presets": presets}


def get_patrol(session: Session, camera_id: int, settings: Settings) -> dict[str, Any]:
    """The camera's patrol (an empty, disabled one when none was set)."""
    cam = get_camera(session, camera_id)
    patrol = cam.patrol or {
        "presets": [],
        "enabled": False,
        "resume_after_s": settings.look_resume_after_s,
    }
    return with_raw(session, camera_id, patrol)


def set_patrol(
    session: Session, settings: Settings, camera_id: int, patrol: dict[str, Any], actor: str
) -> dict[str, Any]:
    """Store the patrol and queue it for the detector side; a stop the head cannot reach
    (its PTZ mapping's declared ranges) is a 422 naming it."""
    cam = get_camera(session, camera_id)
    mapping = mapping_of(active_calibration(session, camera_id))
    for i, p in enumerate(patrol.get("presets", [])):
        try:
            axis = mapping.out_of_reach(p["pan"], p["tilt"], p["zoom"])
        except (GeoError, ValueError):
            axis = "pan"
        if axis is not None:
            ax = getattr(mapping, axis)
            raise InvalidError(
                f"the head cannot {axis} to {p[axis]:g} (its range is "
                f"{min(ax.min, ax.max):g}..{max(ax.min, ax.max):g})",
                ["body", "presets", i, axis],
            )
    cam.patrol = patrol
    full = with_raw(session, camera_id, patrol)
    commands.queue(session, settings, camera_id, "patrol", None, None, full, None, actor)
    return full
