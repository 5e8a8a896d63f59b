"""Calibration versions of a camera."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from app.api.camera_schemas import (
    CalibrationIn,
    CalibrationList,
    CalibrationOut,
    CompareOut,
    Version,
    VersionQ,
)
from app.api.deps import DB, Admin, Reader
from app.api.params import ZOOM_MAX, Id, PanQ, Real, TiltQ
from app.errors import NotFoundError
from app.services import calibration_compare
from app.services import calibrations as cal_service

router = APIRouter(prefix="/cameras/{camera_id}/calibrations", tags=["calibration"])


@router.post("", response_model=CalibrationOut, status_code=201)
def add_calibration(camera_id: Id, body: CalibrationIn, db: DB, who: Admin) -> Any:  # type: ignore[valid-type]
    """Add a calibration version; it becomes the active one."""
    cal = cal_service.add_calibration(db, camera_id, body.model_dump(), who.actor)  # type: ignore[attr-defined]
    db.commit()
    return cal


@router.get("", response_model=CalibrationList)
def list_calibrations(camera_id: Id, db: DB, _: Reader) -> dict[str, Any]:
    """All versions of this camera's calibration; those that no longer parse are listed
    under `unreadable` with why."""
    items, unreadable = cal_service.list_calibrations(db, camera_id)
    return {"items": items, "unreadable": unreadable}


@router.get("/compare", response_model=CompareOut)
def compare(
    camera_id: Id,
    db: DB,
    _: Reader,
    a: Annotated[VersionQ, Query(description="first version")],
    b: Annotated[VersionQ, Query(description="second version")],
    pan: PanQ = 0.0,
    tilt: TiltQ = 0.0,
    zoom: Annotated[
        Real | None, Query(gt=0, le=ZOOM_MAX, description="default: a zoom both can use")
    ] = None,
) -> dict[str, Any]:
    """What differs between two versions and how far it moves ground points at a PTZ state."""
    calibration_compare.check_versions(a, b)
    return calibration_compare.compare(db, camera_id, a, b, pan, tilt, zoom)


@router.get("/{version}", response_model=CalibrationOut)
def get_version(camera_id: Id, version: Version, db: DB, _: Reader) -> Any:
    """One version with its provenance."""
    return cal_service.answer(cal_service.get_version(db, camera_id, version))


@router.get(
    "/{version}/report.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}, "description": "the fit's report"}},
)
def report(camera_id: Id, version: Version, db: DB, _: Reader) -> Response:
    """The PNG report of a fitted version (404 for versions entered by hand)."""
    cal = cal_service.get_version(db, camera_id, version, check=False)
    if cal.report_png is None:
        raise NotFoundError(f"version {version} was entered by hand and has no report")
    return Response(cal.report_png, media_type="image/png")


@router.post("/{version}/activate", response_model=CalibrationOut)
def activate(camera_id: Id, version: Version, db: DB, who: Admin) -> Any:
    """Make this version the active one again (409 when it no longer parses)."""
    cal = cal_service.activate(db, camera_id, version, who.actor)
    db.commit()
    return cal_service.answer(cal)
