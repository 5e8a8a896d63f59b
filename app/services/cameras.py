"""Cameras: create, change, delete; a camera must stand on valid ground of its DEM."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import delete_audited, get_or_404, page_of
from app.db.models import Camera, Dem, Mine, redact_url
from app.errors import InvalidError
from app.services import dem_cache

CAMERA_FIELDS = (
    "name",
    "latitude",
    "longitude",
    "height_m",
    "mast_height_m",
    "image_width",
    "image_height",
    "dem_id",
    "max_range_m",
    "live_url",
    "live_max_fps",
    "live_max_width",
    "live_max_kbps",
)
NULLABLE = ("height_m", "mast_height_m", "live_url")


def _audited(changes: dict[str, Any]) -> dict[str, Any]:
    """Changes as the audit log keeps them: a source URL without its credentials."""
    if "live_url" in changes:
        changes["live_url"] = redact_url(changes["live_url"])
    return changes


def _mines(session: Session, ids: list[int]) -> list[Mine]:
    """The mines with these ids; InvalidError naming the missing ones."""
    if not ids:
        return []
    found = list(session.scalars(select(Mine).where(Mine.id.in_(ids))))
    missing = sorted(set(ids) - {m.id for m in found})
    if missing:
        raise InvalidError(f"no mines with ids {missing}", ["body", "mine_ids"])
    return found


def ground_height(session: Session, dem_id: int, lat: float, lon: float) -> float:
    """DEM height under a WGS84 point; InvalidError when off the DEM or on no-data."""
    dem = session.get(Dem, dem_id)
    if dem is None:
        raise InvalidError(f"no DEM {dem_id}", ["body", "dem_id"])
    if dem.base_dem_id is not None:
        raise InvalidError(
            f"DEM {dem_id} is a survey patch of DEM {dem.base_dem_id}; give the camera the "
            f"base DEM {dem.base_dem_id} (its surveys are applied by time)",
            ["body", "dem_id"],
        )
    grid = dem_cache.get_window(session, dem_id, lat, lon, 0.0)  # the cells around it
    x, y = grid.link.from_wgs84(lon, lat)
    if not grid.contains(x, y):
        raise InvalidError(
            f"camera position ({lat}, {lon}) is outside DEM {dem_id}", ["body", "latitude"]
        )
    h = float(grid.sample(np.array([x]), np.array([y]))[0])
    if not np.isfinite(h):
        raise InvalidError(
            f"camera position ({lat}, {lon}) is on a no-data cell of DEM {dem_id}",
            ["body", "latitude"],
        )
    return h


def _check_heights(height_m: float | None, mast_height_m: float | None) -> None:
    """Exactly one of height_m and mast_height_m."""
    if (height_m is None) == (mast_height_m is None):
        raise InvalidError("give exactly one of height_m and mast_height_m", ["body", "height_m"])


def create_camera(session: Session, data: dict[str, Any], actor: str) -> Camera:
    """A new camera placed on its DEM."""
    _check_heights(data.get("height_m"), data.get("mast_height_m"))
    ground = ground_height(session, data["dem_id"], data["latitude"], data["longitude"])
    cam = Camera(
        **{k: data[k] for k in CAMERA_FIELDS if data.get(k) is not None}, ground_height_m=ground
    )
    cam.mines = _mines(session, data.get("mine_ids") or [])
    session.add(cam)
    session.flush()
    audit.record(
        session,
        actor,
        "camera.create",
        "camera",
        cam.id,
        {"name": cam.name, "dem_id": cam.dem_id, "mine_ids": cam.mine_ids},
    )
    return cam


def lock_camera(session: Session, camera_id: int) -> Camera | None:
    """The camera's row, locked until the transaction ends (PostgreSQL; SQLite writes one
    transaction at a time anyway), its attributes read afresh."""
    return session.scalars(
        select(Camera)
        .where(Camera.id == camera_id)
        .with_for_update()
        .execution_options(populate_existing=True)
    ).one_or_none()


def get_camera(session: Session, camera_id: int) -> Camera:
    """One camera or NotFoundError."""
    return get_or_404(session, Camera, camera_id, "camera")


def update_camera(session: Session, camera_id: int, data: dict[str, Any], actor: str) -> Camera:
    """Change the given fields; the position is re-checked against the DEM."""
    cam = get_camera(session, camera_id)
    changes = {k: data[k] for k in CAMERA_FIELDS if k in data and data[k] != getattr(cam, k)}
    if "height_m" in data and data["height_m"] is not None and "mast_height_m" not in data:
        data["mast_height_m"] = None
    if "mast_height_m" in data and data["mast_height_m"] is not None and "height_m" not in data:
        data["height_m"] = None
    nullable = NULLABLE
    merged = {
        k: data[k] if k in data and (data[k] is not None or k in nullable) else getattr(cam, k)
        for k in CAMERA_FIELDS
    }
    _check_heights(merged["height_m"], merged["mast_height_m"])
    ground = ground_height(session, merged["dem_id"], merged["latitude"], merged["longitude"])
    for k, v in merged.items():
        setattr(cam, k, v)
    cam.ground_height_m = ground
    if data.get("mine_ids") is not None:
        cam.mines = _mines(session, data["mine_ids"])
        changes["mine_ids"] = cam.mine_ids
    audit.record(session, actor, "camera.update", "camera", cam.id, _audited(changes))
    return cam


def delete_camera(session: Session, camera_id: int, actor: str) -> None:
    """Delete a camera."""
    cam = get_camera(session, camera_id)
    delete_audited(session, cam, actor, "camera.delete", "camera", {"name": cam.name})


def list_cameras(
    session: Session, cursor: str | None, limit: int
) -> tuple[list[Camera], str | None]:
    """One page of cameras."""
    return page_of(session, Camera, cursor, limit)


def mark_active(cam: Camera) -> None:
    """Note that the camera sent something (written at most every 10 s); it is online."""
    now = datetime.now(UTC)
    if cam.last_activity_at is None or (now - cam.last_activity_at).total_seconds() > 10:
        cam.last_activity_at = now
    if cam.offline_notified_at is not None:
        cam.offline_notified_at = None
