"""What ingest needs of a camera (row, monitored mines, active calibration, DEM), cached
per process and checked with one query per batch.

The check reads the versions of everything a batch depends on in one statement: the
camera's `updated_at` (any edit of the row, activity included), its set of monitored
mines, the id of its active calibration (versions are immutable; activating another
changes the id), its DEM's content hash, and the count and newest `updated_at` of the
mines and restricted zones (the area index's generations). When any differs from the
cached snapshot the rows are fetched again, so an edit made by any process is seen by
the next batch of every process. The cached ORM objects are detached and never written.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import String, cast, func, select, update
from sqlalchemy.orm import Session, selectinload

from app.db.models import Camera, CameraCalibration, Dem, Mine, RestrictedZone, camera_mines
from app.errors import NotFoundError

ACTIVITY_EVERY_S = 10.0  # as cameras.mark_active


@dataclass(frozen=True)
class CameraState:
    """A camera with its mines, active calibration (or None) and DEM, at one version."""

    camera: Camera
    calibration: CameraCalibration | None
    dem: Dem
    version: tuple[Any, ...]
    mines_gen: tuple[Any, ...]
    zones_gen: tuple[Any, ...]


_lock = threading.Lock()
_states: dict[int, CameraState] = {}


def _version_query(camera_id: int) -> Any:
    """One row of every version a batch depends on."""
    cal = (
        select(CameraCalibration.id)
        .where(CameraCalibration.camera_id == Camera.id, CameraCalibration.is_active.is_(True))
        .scalar_subquery()
    )
    dem = select(Dem.sha256).where(Dem.id == Camera.dem_id).scalar_subquery()
    mines = (
        select(func.aggregate_strings(cast(camera_mines.c.mine_id, String), ","))
        .where(camera_mines.c.camera_id == Camera.id)
        .scalar_subquery()
    )
    return select(
        Camera.updated_at,
        Camera.last_activity_at,
        Camera.offline_notified_at,
        cal,
        dem,
        mines,
        select(func.count(Mine.id)).scalar_subquery(),
        select(func.max(Mine.updated_at)).scalar_subquery(),
        select(func.count(RestrictedZone.id)).scalar_subquery(),
        select(func.max(RestrictedZone.updated_at)).scalar_subquery(),
    ).where(Camera.id == camera_id)


def camera_state(session: Session, camera_id: int) -> CameraState:
    """The camera's current state (404 when there is none); marks it active."""
    row = session.execute(_version_query(camera_id)).one_or_none()
    if row is None:
        raise NotFoundError(f"no camera {camera_id}")
    updated, last_activity, notified, cal_id, sha, mines, mc, mm, zc, zm = row
    version = (updated, cal_id, sha, mines, mc, mm, zc, zm)
    with _lock:
        hit = _states.get(camera_id)
    if hit is None or hit.version != version:
        hit = _load(session, camera_id, version, (mc, mm), (zc, zm))
    _touch(session, camera_id, last_activity, notified)
    return hit


def _load(
    session: Session,
    camera_id: int,
    version: tuple[Any, ...],
    mines_gen: tuple[Any, ...],
    zones_gen: tuple[Any, ...],
) -> CameraState:
    """Fetch the rows into a fresh snapshot (outside this session's identity map)."""
    with Session(bind=session.connection()) as s:  # same transaction, own identity map
        cam = s.scalar(
            select(Camera).where(Camera.id == camera_id).options(selectinload(Camera.mines))
        )
        if cam is None:
            raise NotFoundError(f"no camera {camera_id}")
        cal = s.scalar(
            select(CameraCalibration).where(
                CameraCalibration.camera_id == camera_id, CameraCalibration.is_active.is_(True)
            )
        )
        dem = s.get(Dem, cam.dem_id)
        assert dem is not None
        s.expunge_all()
    state = CameraState(cam, cal, dem, version, mines_gen, zones_gen)
    with _lock:
        _states[camera_id] = state
    return state


def _touch(
    session: Session, camera_id: int, last_activity: datetime | None, notified: datetime | None
) -> None:
    """Note that the camera sent something (at most every 10 s); it is online."""
    now = datetime.now(UTC)
    values: dict[str, Any] = {}
    if last_activity is None or (now - last_activity).total_seconds() > ACTIVITY_EVERY_S:
        values["last_activity_at"] = now
    if notified is not None:
        values["offline_notified_at"] = None
    if values:
        session.connection().execute(update(Camera).where(Camera.id == camera_id).values(**values))


def forget() -> None:
    """Drop every snapshot (tests)."""
    with _lock:
        _states.clear()
