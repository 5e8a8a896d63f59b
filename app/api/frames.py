"""Camera frames: upload, the newest frame's metadata, the JPEG itself."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Path, UploadFile
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Ingestor, Reader, get_settings
from app.api.params import Id, Instant, MovingForm, PanForm, RawZoomForm, SpaceForm, TiltForm
from app.api.schemas import Out
from app.config import Settings
from app.services import frames as frame_service
from app.services.cameras import get_camera

router = APIRouter(tags=["ingest"])
FrameId = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$")]


class FrameStored(Out):
    """A frame just stored."""

    frame_id: str
    camera_id: int
    width: int
    height: int
    ptz: PtzReading = Field(description="the native reading stored (ONVIF values mapped)")
    moving: bool


class PtzReading(Out):
    """A PTZ reading in the camera's own units."""

    pan: float
    tilt: float
    zoom: float


class RawReading(PtzReading):
    """What the head reported, when it was not in native degrees."""

    space: str


class FrameOut(Out):
    """What a client needs to draw on a frame; the JPEG is at `url`."""

    frame_id: str
    camera_id: int
    captured_at: datetime
    ptz: PtzReading
    ptz_raw: RawReading | None = Field(description="as the head reported it (ONVIF values)")
    moving: bool = Field(description="the head was slewing")
    width: int
    height: int
    is_evidence: bool = Field(description="kept as an alarm's evidence (never expires)")
    url: str


def _frame_meta(f: Any) -> dict[str, Any]:
    """A FrameOut's fields from a stored frame."""
    return {
        "frame_id": f.id,
        "camera_id": f.camera_id,
        "captured_at": f.captured_at,
        "ptz": {"pan": f.pan, "tilt": f.tilt, "zoom": f.zoom},
        "ptz_raw": f.ptz_raw,
        "moving": f.moving,
        "width": f.width,
        "height": f.height,
        "is_evidence": f.is_evidence,
        "url": f"/api/v1/frames/{f.id}.jpg",
    }


@router.post("/cameras/{camera_id}/frames", status_code=201, response_model=FrameStored)
def post_frame(
    camera_id: Id,
    db: DB,
    _: Ingestor,
    settings: Annotated[Settings, Depends(get_settings)],
    file: Annotated[UploadFile, File(description="the JPEG frame")],
    captured_at: Annotated[Instant, Form()],
    pan: PanForm,
    tilt: TiltForm,
    zoom: RawZoomForm,
    space: SpaceForm = "native",
    moving: MovingForm = False,
) -> dict[str, Any]:
    """Store a frame with its PTZ state (ONVIF values are mapped by the active calibration's
    PTZ mapping; a frame of a moving head is stored but never used as a reference view)."""
    cam = get_camera(db, camera_id)
    f = frame_service.store_frame(
        db,
        cam,
        file.file.read(),
        {"pan": pan, "tilt": tilt, "zoom": zoom, "space": space, "moving": moving},
        captured_at,
        settings.frame_ttl_s,
        settings.max_future_s,
        settings.max_image_pixels,
    )
    db.commit()
    return {
        "frame_id": f.id,
        "camera_id": camera_id,
        "width": f.width,
        "height": f.height,
        "ptz": {"pan": f.pan, "tilt": f.tilt, "zoom": f.zoom},
        "moving": f.moving,
    }


@router.get("/cameras/{camera_id}/frames/latest", response_model=FrameOut)
def latest_frame(
    camera_id: Id, db: DB, _: Reader, settings: Annotated[Settings, Depends(get_settings)]
) -> dict[str, Any]:
    """The newest frame of a camera (metadata; the JPEG is at `url`)."""
    get_camera(db, camera_id)
    return _frame_meta(frame_service.latest_frame(db, camera_id, settings.max_future_s))


@router.get(
    "/frames/{frame_id}.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "the stored JPEG"}},
)
def frame_jpeg(frame_id: FrameId, db: DB, _: Reader) -> Response:
    """A stored frame."""
    f = frame_service.get_frame(db, frame_id)
    return Response(
        f.jpeg, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=3600"}
    )
