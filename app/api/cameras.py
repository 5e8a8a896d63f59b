"""PTZ cameras: position, image size, DEM, monitored mines."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any
from urllib.parse import urlsplit

from fastapi import APIRouter
from fastapi.responses import Response
from pydantic import AfterValidator, Field

from app.api.deps import DB, Admin, Reader
from app.api.params import DbId, Id, Line, Paging
from app.api.schemas import In, ListOf, Out
from app.services import cameras as camera_service

router = APIRouter(prefix="/cameras", tags=["cameras"])


# a live source: an MJPEG-over-HTTP or RTSP URL the server opens while someone watches
def _check_url(url: str) -> str:
    """A source URL with a host and a valid port (ValueError otherwise: a 422)."""
    parts = urlsplit(url)
    _ = parts.port  # raises ValueError for a port that is not a number 0..65535
    if not parts.hostname:
        raise ValueError("the URL has no host")
    return url


LiveUrl = Annotated[
    str,
    AfterValidator(_check_url),
    Field(
        min_length=8,
        max_length=2000,
        pattern=r"^(https?|rtsps?)://[^\s]+$",
        description="http(s):// MJPEG or rtsp(s):// source; its credentials are never answered",
    ),
]
LIVE_FPS = Field(ge=0.2, le=30, description="frames per second sent to viewers at most")
LIVE_WIDTH = Field(ge=160, le=3840, description="picture width sent to viewers at most (px)")
LIVE_KBPS = Field(ge=50, le=100000, description="bit rate sent to each viewer at most (kbit/s)")


class CameraIn(In):
    """A camera: give `height_m` (DEM datum) or `mast_height_m` (above ground), not both."""

    name: Line = Field(min_length=1, max_length=200)
    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    height_m: float | None = Field(default=None, ge=-500, le=9000)
    mast_height_m: float | None = Field(default=None, ge=0, le=1000)
    image_width: int = Field(ge=16, le=20000)
    image_height: int = Field(ge=16, le=20000)
    dem_id: DbId
    mine_ids: list[DbId] = Field(default_factory=list, max_length=1000)
    max_range_m: float = Field(default=20000.0, ge=100, le=100000)
    live_url: LiveUrl | None = None
    live_max_fps: Annotated[float, LIVE_FPS] = 5.0
    live_max_width: Annotated[int, LIVE_WIDTH] = 1280
    live_max_kbps: Annotated[int, LIVE_KBPS] = 4000


class CameraPatch(In):
    """Changes to a camera; fields left out stay as they are."""

    name: Line | None = Field(default=None, min_length=1, max_length=200)
    latitude: float | None = Field(default=None, ge=-90, le=90)
    longitude: float | None = Field(default=None, ge=-180, le=180)
    height_m: float | None = Field(default=None, ge=-500, le=9000)
    mast_height_m: float | None = Field(default=None, ge=0, le=1000)
    image_width: int | None = Field(default=None, ge=16, le=20000)
    image_height: int | None = Field(default=None, ge=16, le=20000)
    dem_id: DbId | None = None
    mine_ids: list[DbId] | None = Field(default=None, max_length=1000)
    max_range_m: float | None = Field(default=None, ge=100, le=100000)
    live_url: LiveUrl | None = Field(default=None, description="null removes the live source")
    live_max_fps: Annotated[float, LIVE_FPS] | None = None
    live_max_width: Annotated[int, LIVE_WIDTH] | None = None
    live_max_kbps: Annotated[int, LIVE_KBPS] | None = None


class CameraOut(Out):
    """A stored camera; `effective_height_m` is its height in the DEM datum."""

    id: int
    name: str
    latitude: float
    longitude: float
    height_m: float | None
    mast_height_m: float | None
    ground_height_m: float
    effective_height_m: float
    image_width: int
    image_height: int
    dem_id: int
    mine_ids: list[int]
    max_range_m: float
    live_source: str | None = Field(description="the live source without its credentials")
    live_max_fps: float
    live_max_width: int
    live_max_kbps: int
    last_activity_at: datetime | None = Field(description="when it last sent a frame or detections")
    created_at: datetime
    updated_at: datetime


@router.post("", response_model=CameraOut, status_code=201)
def create_camera(body: CameraIn, db: DB, who: Admin) -> Any:
    """Create a camera; it must stand on a valid cell of its DEM."""
    cam = camera_service.create_camera(db, body.model_dump(), who.actor)
    db.commit()
    return cam


@router.get("", response_model=ListOf[CameraOut])
def list_cameras(db: DB, _: Reader, page: Paging) -> dict[str, Any]:
    """All cameras."""
    items, nxt = camera_service.list_cameras(db, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.get("/{camera_id}", response_model=CameraOut)
def get_camera(camera_id: Id, db: DB, _: Reader) -> Any:
    """One camera."""
    return camera_service.get_camera(db, camera_id)


@router.put("/{camera_id}", response_model=CameraOut)
def update_camera(camera_id: Id, body: CameraPatch, db: DB, who: Admin) -> Any:
    """Change a camera."""
    data = body.model_dump(exclude_unset=True)
    cam = camera_service.update_camera(db, camera_id, data, who.actor)
    db.commit()
    return cam


@router.delete("/{camera_id}", status_code=204)
def delete_camera(camera_id: Id, db: DB, who: Admin) -> Response:
    """Delete a camera."""
    camera_service.delete_camera(db, camera_id, who.actor)
    db.commit()
    return Response(status_code=204)
