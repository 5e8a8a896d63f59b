"""The frame on the map: a camera frame orthorectified onto the terrain (PNG + bounds)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Reader, get_settings
from app.api.params import Id
from app.api.schemas import Out
from app.config import Settings
from app.errors import InvalidError
from app.geo.ortho import MAX_SIDE
from app.services import ortho as ortho_service

router = APIRouter(tags=["ortho"])
FrameId = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$")]
# a few sizes and whole zoom levels only: each distinct one is a sampling map to build and
# cache, so a reader cannot force a cold build on every request by varying them
SIZES = (256, 512, 1024, MAX_SIDE)
MapZoom = Annotated[
    int | None,
    Query(ge=0, le=24, description="Leaflet zoom level (whole) whose resolution to draw at"),
]
Size = Annotated[
    int | None,
    Query(
        description="pixels on the longer side, instead of zoom: 256, 512, 1024 or 2048",
        json_schema_extra={"enum": list(SIZES)},
    ),
]
PNG_DOC = {
    200: {
        "content": {"image/png": {}},
        "description": "RGBA PNG, transparent where the ground is hidden, off the frame or "
        "out of range; X-Ortho-Bounds: south,west,north,east (degrees, EPSG:3857 image)",
    },
    503: {"description": "the process's map builds are all busy; Retry-After says when"},
}


class Bounds(Out):
    """The image's corners in degrees (for L.imageOverlay: [[south, west], [north, east]])."""

    south: float
    west: float
    north: float
    east: float


class OrthoOut(Out):
    """Where a frame's ortho image lies on the map, and where to fetch it."""

    frame_id: str
    camera_id: int
    captured_at: datetime
    bounds: Bounds
    width: int
    height: int
    png_url: str = Field(description="the PNG of this frame at the same zoom or size")


def _choice(zoom: int | None, size: int | None) -> tuple[int | None, int | None]:
    """Zoom or size, not both (neither: 1024 pixels on the longer side)."""
    if zoom is not None and size is not None:
        raise InvalidError("give zoom or size, not both", ["query", "size"])
    if size is not None and size not in SIZES:
        raise InvalidError(f"size must be one of {', '.join(map(str, SIZES))}", ["query", "size"])
    return zoom, size


def _plan(
    db: DB, camera_id: int, frame_id: str | None, zoom: int | None, size: int | None, s: Settings
) -> ortho_service.Plan:
    zoom, size = _choice(zoom, size)
    return ortho_service.plan(db, camera_id, frame_id, zoom, size, s.max_future_s)


def _png(p: ortho_service.Plan, request: Request, cache: str) -> Response:
    """The PNG answer with its bounds and validators."""
    headers = {
        "X-Ortho-Bounds": ",".join(repr(v) for v in p.bounds),
        "X-Ortho-Frame-Id": p.frame.id,
        "Cache-Control": cache,
        "ETag": p.etag,
    }
    if request.headers.get("if-none-match") == p.etag:
        return Response(status_code=304, headers=headers)
    png, source = ortho_service.render(p)
    return Response(png, media_type="image/png", headers={**headers, "X-Ortho-Cache": source})


def _meta(p: ortho_service.Plan, zoom: int | None, size: int | None) -> dict[str, object]:
    """An OrthoOut of a plan."""
    s, w, n, e = p.bounds
    f = p.frame
    query = f"?zoom={zoom}" if zoom is not None else f"?size={size}" if size else ""
    return {
        "frame_id": f.id,
        "camera_id": f.camera_id,
        "captured_at": f.captured_at,
        "bounds": {"south": s, "west": w, "north": n, "east": e},
        "width": p.extent.width,
        "height": p.extent.height,
        "png_url": f"/api/v1/cameras/{f.camera_id}/frames/{f.id}/ortho.png{query}",
    }


Cfg = Annotated[Settings, Depends(get_settings)]


@router.get(
    "/cameras/{camera_id}/frames/latest/ortho.png", response_class=Response, responses=PNG_DOC
)
def latest_ortho_png(
    camera_id: Id,
    request: Request,
    db: DB,
    _: Reader,
    settings: Cfg,
    zoom: MapZoom = None,
    size: Size = None,
) -> Response:
    """The camera's newest still frame (not taken while the head was moving) draped on the
    terrain (never cached by the browser)."""
    p = _plan(db, camera_id, None, zoom, size, settings)
    return _png(p, request, "no-store")


@router.get("/cameras/{camera_id}/frames/latest/ortho", response_model=OrthoOut)
def latest_ortho(
    camera_id: Id, db: DB, _: Reader, settings: Cfg, zoom: MapZoom = None, size: Size = None
) -> dict[str, object]:
    """Bounds and size of the newest still frame's ortho image, and its PNG's address."""
    p = _plan(db, camera_id, None, zoom, size, settings)
    return _meta(p, *_choice(zoom, size))


@router.get(
    "/cameras/{camera_id}/frames/{frame_id}/ortho.png", response_class=Response, responses=PNG_DOC
)
def frame_ortho_png(
    camera_id: Id,
    frame_id: FrameId,
    request: Request,
    db: DB,
    _: Reader,
    settings: Cfg,
    zoom: MapZoom = None,
    size: Size = None,
) -> Response:
    """A frame draped on the terrain: each map pixel's ground point projected into the frame
    (with the camera's active calibration), transparent where hidden, off the frame or
    beyond the camera's range."""
    p = _plan(db, camera_id, frame_id, zoom, size, settings)
    # a frame does not change, but its picture on the map does with a new calibration: the
    # browser revalidates every time (the ETag names the calibration; a 304 is cheap)
    return _png(p, request, "private, no-cache")


@router.get("/cameras/{camera_id}/frames/{frame_id}/ortho", response_model=OrthoOut)
def frame_ortho(
    camera_id: Id,
    frame_id: FrameId,
    db: DB,
    _: Reader,
    settings: Cfg,
    zoom: MapZoom = None,
    size: Size = None,
) -> dict[str, object]:
    """Bounds and size of a frame's ortho image, and its PNG's address."""
    p = _plan(db, camera_id, frame_id, zoom, size, settings)
    return _meta(p, *_choice(zoom, size))
