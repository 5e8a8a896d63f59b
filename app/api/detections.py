"""Ingest: camera frames and detection batches."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Header, Path, Query, UploadFile
from fastapi.responses import JSONResponse, Response
from pydantic import Field
from sqlalchemy.exc import IntegrityError, OperationalError

from app.api.alarms import DetectionOut
from app.api.deps import DB, Ingestor, Reader, get_settings
from app.api.params import Bound, Instant, Paging, Ptz, Real
from app.api.schemas import In
from app.config import Settings
from app.services import frames as frame_service
from app.services.alarm_rules import Rules
from app.services.cameras import get_camera
from app.services.ingest import (
    IngestConfig,
    body_hash,
    idempotency_scope,
    ingest,
    list_detections,
    replay,
)

router = APIRouter(tags=["ingest"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
Px = Annotated[float, Field(ge=-1e5, le=1e5)]
CLASS_PATTERN = r"^[a-z][a-z0-9_-]{0,39}$"


class ObjectIn(In):
    """One detected object."""

    cls: str = Field(alias="class", pattern=CLASS_PATTERN, description="e.g. excavator")
    confidence: float | None = Field(default=None, ge=0, le=1)
    bbox: Annotated[list[Px], Field(min_length=4, max_length=4, description="[x1, y1, x2, y2]")]
    ground_point: Annotated[list[Px], Field(min_length=2, max_length=2)] | None = None
    track_id: str | None = Field(default=None, min_length=1, max_length=100)


class BatchIn(In):
    """Objects seen by one camera at one PTZ state and capture time."""

    camera_id: int = Field(ge=1, le=2**31 - 1)
    captured_at: Instant
    ptz: Ptz
    frame_id: str | None = Field(default=None, pattern=r"^[0-9a-f]{32}$")
    objects: list[ObjectIn] = Field(min_length=1, max_length=500)


def ingest_config(settings: Annotated[Settings, Depends(get_settings)]) -> IngestConfig:
    """Rule settings of this app."""
    return IngestConfig(
        Rules(
            settings.alarm_inertia,
            settings.alarm_min_dwell_s,
            settings.episode_timeout_s,
            settings.track_gate_m,
            settings.track_gate_s,
            settings.evidence_window_s,
        ),
        settings.mining_class_set(),
        settings.max_future_s,
    )


@router.post("/detections", status_code=201)
def post_detections(
    body: BatchIn,
    db: DB,
    who: Ingestor,
    cfg: Annotated[IngestConfig, Depends(ingest_config)],
    idempotency_key: Annotated[str | None, Header(min_length=1, max_length=200)] = None,
) -> JSONResponse:
    """Locate, classify, track and store a batch (all or nothing)."""
    data = body.model_dump(by_alias=True)
    sha = body_hash(data) if idempotency_key is not None else ""
    scope = idempotency_scope(who)
    for attempt in range(RETRIES):
        if idempotency_key is not None:
            first = replay(db, scope, idempotency_key, sha)
            if first is not None:
                return JSONResponse(first, status_code=201)
        try:
            out = ingest(db, scope, data, idempotency_key, cfg)
            db.commit()
            return JSONResponse(out, status_code=201)  # plain JSON types: no re-encoding
        except (IntegrityError, OperationalError) as exc:
            # a concurrent batch created the same track or key first, or the database
            # broke a lock cycle: start the unit of work again (it saw nothing of this one)
            db.rollback()
            if attempt == RETRIES - 1 or not _retryable(exc):
                raise
    raise AssertionError("unreachable")


RETRIES = 4


def _retryable(exc: Exception) -> bool:
    """Unique clashes, deadlocks and serialization failures are worth another try."""
    if isinstance(exc, IntegrityError):
        return True
    code = getattr(getattr(exc, "orig", None), "sqlstate", None)
    return code in ("40P01", "40001") or "database is locked" in str(exc)


@router.get("/detections")
def get_detections(
    db: DB,
    _: Reader,
    page: Paging,
    camera_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    relation: Annotated[str | None, Query(max_length=24)] = None,
    since: Annotated[Bound | None, Query(description="captured at or after")] = None,
) -> dict[str, Any]:
    """Stored detections, newest first (for the map's recent positions)."""
    rows, nxt = list_detections(db, camera_id, relation, since, page.cursor, page.limit)
    return {
        "items": [DetectionOut.model_validate(r).model_dump(by_alias=True) for r in rows],
        "next_cursor": nxt,
    }


@router.post("/cameras/{camera_id}/frames", status_code=201)
def post_frame(
    camera_id: Id,
    db: DB,
    _: Ingestor,
    settings: Annotated[Settings, Depends(get_settings)],
    file: Annotated[UploadFile, File(description="the JPEG frame")],
    captured_at: Annotated[Instant, Form()],
    pan: Annotated[float, Form(ge=-3600, le=3600)],
    tilt: Annotated[float, Form(ge=-360, le=360)],
    zoom: Annotated[Real, Form(gt=0, le=1e4)],
) -> dict[str, Any]:
    """Store a frame with its PTZ state; returns its id."""
    cam = get_camera(db, camera_id)
    f = frame_service.store_frame(
        db,
        cam,
        file.file.read(),
        {"pan": pan, "tilt": tilt, "zoom": zoom},
        captured_at,
        settings.frame_ttl_s,
        settings.max_future_s,
        settings.max_image_pixels,
    )
    db.commit()
    return {"frame_id": f.id, "camera_id": camera_id, "width": f.width, "height": f.height}


def _frame_meta(f: Any) -> dict[str, Any]:
    """What a client needs to draw on a frame."""
    return {
        "frame_id": f.id,
        "camera_id": f.camera_id,
        "captured_at": f.captured_at,
        "ptz": {"pan": f.pan, "tilt": f.tilt, "zoom": f.zoom},
        "width": f.width,
        "height": f.height,
        "is_evidence": f.is_evidence,
        "url": f"/api/v1/frames/{f.id}.jpg",
    }


@router.get("/cameras/{camera_id}/frames/latest")
def latest_frame(
    camera_id: Id, db: DB, _: Reader, settings: Annotated[Settings, Depends(get_settings)]
) -> dict[str, Any]:
    """The newest frame of a camera (metadata; the JPEG is at `url`)."""
    get_camera(db, camera_id)
    return _frame_meta(frame_service.latest_frame(db, camera_id, settings.max_future_s))


@router.get("/frames/{frame_id}.jpg", response_class=Response)
def frame_jpeg(
    frame_id: Annotated[str, Path(pattern=r"^[0-9a-f]{32}$")], db: DB, _: Reader
) -> Response:
    """A stored frame."""
    f = frame_service.get_frame(db, frame_id)
    return Response(
        f.jpeg, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=3600"}
    )
