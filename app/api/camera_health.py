"""Camera health and pose: health of every camera, pose-error history, checks on demand,
accepting a correction, and the reference views of the active calibration."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query
from fastapi.responses import Response
from pydantic import Field

from app.api.camera_schemas import CalibrationOut
from app.api.deps import DB, Admin, Operator, Reader, get_settings
from app.api.params import DbId, Id
from app.api.schemas import In, Out
from app.config import Settings
from app.errors import ConflictError
from app.services import calibrations as cal_service
from app.services import reference_views as ref_service
from app.services.camera_health import Policy, check_out, every_health, health, pose_health
from app.services.cameras import get_camera
from app.services.checker import check_camera
from app.services.pose_correction import accept

router = APIRouter(prefix="/cameras", tags=["camera health"])
FrameIdStr = Annotated[str, Field(pattern=r"^[0-9a-f]{32}$")]


def policy(settings: Annotated[Settings, Depends(get_settings)]) -> Policy:
    """The drift and health policy of this app."""
    return Policy.from_settings(settings)


Pol = Annotated[Policy, Depends(policy)]


class CheckOut(Out):
    """One check of a camera's frame: image health and the pose error where measured."""

    id: int
    checked_at: datetime
    frame_id: str
    captured_at: datetime
    calibration_version: int | None
    verdict: str = Field(description="ok, dark, blurred, low_contrast or scene_changed")
    sharpness: float = Field(description="variance of the Laplacian at 640 px wide")
    brightness: float
    contrast: float
    scene_change: float | None = Field(description="0 same picture .. 1 different")
    pose_method: str | None = Field(description="registration, skyline, or none")
    pose_ok: bool
    pose_reason: str = Field(description="why the pose could not be measured")
    pan_error_deg: float | None
    tilt_error_deg: float | None
    roll_error_deg: float | None
    error_deg: float | None = Field(description="the largest axis error")
    sigma_deg: float | None
    inliers: int | None
    error_m: float | None = Field(description="ground displacement at the median detection range")
    reference_view_id: int | None
    reasons: list[str]


class HealthOut(Out):
    """A camera's health: green, amber or red, and why."""

    camera_id: int
    state: str = Field(description="green, amber or red")
    reasons: list[str] = Field(description="codes: offline, drifted, dark, blurred, …")
    online: bool
    last_activity_at: datetime | None
    last_frame_at: datetime | None
    frames_per_minute: float
    picture: str | None
    pose_error_deg: float | None = Field(description="while drifted: the measured error")
    latest_check: CheckOut | None
    fault_alarm_id: int | None


class HealthList(Out):
    """The health of every camera."""

    items: list[HealthOut]


class PoseHealthOut(Out):
    """The pose error of a camera: the latest measurement and the history of checks."""

    camera_id: int
    threshold_deg: float
    checks_to_drift: int
    drifted: bool
    error_deg: float | None
    state: str = Field(description="ok, drifted or unknown")
    latest_error_deg: float | None
    latest: CheckOut | None
    history: list[CheckOut]
    reference_views: int


class CheckResult(Out):
    """A check made on demand and the camera.* events it caused."""

    check: CheckOut
    events: list[str]


class AcceptIn(In):
    """Which measurement to accept (the newest registration of the active version if none)."""

    check_id: DbId | None = None


class ReferenceIn(In):
    """Which frame becomes a reference view (the newest still frame if none)."""

    frame_id: FrameIdStr | None = None


class ReferenceOut(Out):
    """A reference view of the active calibration; its JPEG is at `url`."""

    id: int
    camera_id: int
    calibration_id: int
    source: str = Field(description="manual or auto (the first still frame of a view)")
    frame_id: str | None
    captured_at: datetime
    pan: float
    tilt: float
    zoom: float
    created_by: str
    created_at: datetime
    url: str


def _ref(r: Any) -> dict[str, Any]:
    """A reference view as answered."""
    return {
        **{k: getattr(r, k) for k in ReferenceOut.model_fields if k != "url"},
        "url": f"/api/v1/cameras/{r.camera_id}/reference-views/{r.id}.jpg",
    }


@router.get("/health", response_model=HealthList)
def all_health(db: DB, _: Reader, p: Pol) -> dict[str, Any]:
    """The health of every camera (for the camera list and the map icons)."""
    return {"items": every_health(db, p)}


@router.get("/{camera_id}/health", response_model=HealthOut)
def camera_health(camera_id: Id, db: DB, _: Reader, p: Pol) -> dict[str, Any]:
    """Online, picture, pose error, last frame, frame rate, and a colour with reasons."""
    return health(db, get_camera(db, camera_id), p)


@router.get("/{camera_id}/pose-health", response_model=PoseHealthOut)
def get_pose_health(
    camera_id: Id, db: DB, _: Reader, p: Pol, limit: Annotated[int, Query(ge=1, le=1000)] = 200
) -> dict[str, Any]:
    """The latest pose error in degrees and metres, and the history of checks."""
    return pose_health(db, camera_id, p, limit)


@router.post("/{camera_id}/pose-health/check", response_model=CheckResult)
def check_now(
    camera_id: Id,
    db: DB,
    _: Operator,
    p: Pol,
    settings: Annotated[Settings, Depends(get_settings)],
) -> dict[str, Any]:
    """Check the camera's newest still frame now (registration takes a second or so)."""
    get_camera(db, camera_id)
    check, sent = check_camera(db, camera_id, p, settings.auto_correct_pose)
    if check is None:
        raise ConflictError(f"camera {camera_id} has no still frame to check")
    db.commit()
    return {"check": check_out(check), "events": sent}


@router.post("/{camera_id}/pose-health/accept", response_model=CalibrationOut, status_code=201)
def accept_correction(camera_id: Id, body: AcceptIn, db: DB, who: Admin) -> dict[str, Any]:
    """Take the measured pose error out of the mount: a new calibration version (method
    `registration`, provenance the check, frame, reference view and fit)."""
    cal = accept(db, camera_id, who.actor, body.check_id)  # type: ignore[attr-defined]
    db.commit()
    return cal_service.answer(cal)


@router.get("/{camera_id}/reference-views", response_model=list[ReferenceOut])
def list_reference_views(camera_id: Id, db: DB, _: Reader) -> list[dict[str, Any]]:
    """The reference views of the active calibration, newest first."""
    return [_ref(r) for r in ref_service.list_views(db, camera_id)]


@router.post("/{camera_id}/reference-views", response_model=ReferenceOut, status_code=201)
def capture_reference_view(camera_id: Id, body: ReferenceIn, db: DB, who: Admin) -> dict[str, Any]:
    """Keep a frame (the newest still one by default) as a reference view of the active
    calibration: capture one right after calibrating, at each preset."""
    r = ref_service.capture(db, camera_id, who.actor, body.frame_id)  # type: ignore[attr-defined]
    db.commit()
    return _ref(r)


@router.get(
    "/{camera_id}/reference-views/{view_id}.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "the reference frame"}},
)
def reference_jpeg(camera_id: Id, view_id: Id, db: DB, _: Reader) -> Response:
    """A reference view's picture."""
    r = ref_service.get_view(db, camera_id, view_id)
    return Response(r.jpeg, media_type="image/jpeg", headers={"Cache-Control": "private"})


@router.delete("/{camera_id}/reference-views/{view_id}", status_code=204)
def delete_reference_view(camera_id: Id, view_id: Id, db: DB, who: Admin) -> Response:
    """Forget a reference view."""
    ref_service.delete_view(db, camera_id, view_id, who.actor)  # type: ignore[attr-defined]
    db.commit()
    return Response(status_code=204)
