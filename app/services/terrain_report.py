"""What terrain a camera's caster uses: the layers in force and the composite (issue 19)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from app.services import terrain
from app.services.calibrations import active_calibration
from app.services.cameras import get_camera
from app.services.dems import get_dem
from app.services.views import camera_position


def camera_terrain(session: Session, camera_id: int, at: datetime | None) -> dict[str, Any]:
    """The base, the patches in force at `at` (None: now, all), the composite and window."""
    cam = get_camera(session, camera_id)
    lat, lon, _h = camera_position(cam, active_calibration(session, camera_id))
    base = get_dem(session, cam.dem_id)
    patches = terrain.patches_at(session, base, at)
    facts = terrain.describe_stack(session, base, patches, lat, lon, cam.max_range_m)
    return {
        "camera_id": cam.id,
        "at": at,
        "base": {
            "dem_id": base.id,
            "name": base.name,
            "crs": base.crs_name,
            "resolution_m": base.resolution_m,
            "bounds_wgs84": base.bounds_wgs84,
        },
        "patches": [
            {
                "dem_id": p.id,
                "name": p.name,
                "surveyed_at": p.surveyed_at,
                "resolution_m": p.resolution_m,
                "bounds_wgs84": p.bounds_wgs84,
                "in_window": used,
            }
            for p, used in zip(patches, facts["in_window"], strict=True)
        ],
        "composite": {
            "composed": any(facts["in_window"]),
            "resampled": facts["resampled"],
            "resolution_m": facts["resolution_m"],
            "width": facts["width"],
            "height": facts["height"],
            "cells": facts["cells"],
        },
        "window": {
            "latitude": lat,
            "longitude": lon,
            "radius_m": cam.max_range_m,
            "bounds_wgs84": facts["bounds_wgs84"],
        },
    }
