"""Calibration versions of a camera."""

from __future__ import annotations

import itertools
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query
from fastapi.responses import Response
from pydantic import Field, model_validator

from app.api.deps import DB, Admin, Reader
from app.api.params import Real
from app.api.schemas import In, Out
from app.errors import NotFoundError
from app.services import calibration_compare
from app.services import calibrations as cal_service

router = APIRouter(prefix="/cameras/{camera_id}/calibrations", tags=["calibration"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
Focal = Annotated[float, Field(gt=1.0, le=1e7)]
Centre = Annotated[float, Field(ge=-1e5, le=1e5)]
Dist = Annotated[list[Annotated[float, Field(ge=-1e3, le=1e3)]], Field(min_length=0, max_length=5)]


def _strictly_increasing(zooms: list[float], what: str) -> None:
    """Refuse a table whose zooms do not increase."""
    if any(b <= a for a, b in itertools.pairwise(zooms)):
        raise ValueError(f"{what} must have strictly increasing zoom")


class LinearZoom(In):
    """fx = zoom · fx1 (the source paper's model)."""

    model: Literal["linear_zoom"]
    fx1: Focal
    fy1: Focal
    cx: Centre
    cy: Centre
    dist: Dist = Field(default_factory=lambda: [0.0] * 5)


class Stop(In):
    """Intrinsics at one zoom."""

    zoom: Real = Field(gt=0, le=1e4)
    fx: Focal
    fy: Focal
    cx: Centre
    cy: Centre
    dist: Dist = Field(default_factory=lambda: [0.0] * 5)


class ZoomTable(In):
    """Stops at increasing zooms; fx, fy interpolate in log space, the rest linearly."""

    model: Literal["zoom_table"]
    stops: list[Stop] = Field(min_length=1, max_length=200)

    @model_validator(mode="after")
    def _increasing(self) -> ZoomTable:
        _strictly_increasing([s.zoom for s in self.stops], "stops")
        return self


class FovEntry(In):
    """A vendor's field of view at one zoom."""

    zoom: Real = Field(gt=0, le=1e4)
    hfov_deg: float = Field(gt=0.01, lt=179)
    vfov_deg: float | None = Field(default=None, gt=0.01, lt=179)


class FovTable(In):
    """A vendor's zoom -> field-of-view table; stored as a zoom table centred on the image."""

    model: Literal["fov_table"]
    entries: list[FovEntry] = Field(min_length=1, max_length=200)
    dist: Dist = Field(default_factory=lambda: [0.0] * 5)

    @model_validator(mode="after")
    def _increasing(self) -> FovTable:
        _strictly_increasing([e.zoom for e in self.entries], "entries")
        return self


IntrinsicsIn = Annotated[LinearZoom | ZoomTable | FovTable, Field(discriminator="model")]


class MountIn(In):
    """PTZ reading -> angles (DESIGN.md §4)."""

    azimuth_offset_deg: float = Field(default=0.0, ge=-720, le=720)
    pan_sign: Literal[-1, 1] = 1
    tilt_offset_deg: float = Field(default=0.0, ge=-180, le=180)
    tilt_sign: Literal[-1, 1] = 1
    roll_deg: float = Field(default=0.0, ge=-180, le=180)
    mount_tilt_deg: float = Field(default=0.0, ge=0, le=45)
    mount_tilt_azimuth_deg: float = Field(default=0.0, ge=-360, le=360)


class CalibrationIn(In):
    """A new calibration version."""

    intrinsics: IntrinsicsIn
    mount: MountIn = Field(default_factory=MountIn)
    refraction_k: float = Field(default=0.13, ge=-1.0, le=1.0)
    pixel_sigma_px: Real = Field(default=1.0, ge=0.01, le=1000)
    calibration_sigma_deg: float = Field(default=0.05, ge=0, le=10)


class CalibrationOut(Out):
    """A stored calibration version."""

    id: int
    camera_id: int
    version: int
    is_active: bool
    intrinsics: dict[str, Any]
    mount: dict[str, Any]
    refraction_k: float
    pixel_sigma_px: float
    calibration_sigma_deg: float
    method: str
    position: dict[str, float] | None
    provenance: dict[str, Any]
    created_by: str
    created_at: datetime


class CalibrationList(Out):
    """All versions, newest first."""

    items: list[CalibrationOut]


@router.post("", response_model=CalibrationOut, status_code=201)
def add_calibration(camera_id: Id, body: CalibrationIn, db: DB, who: Admin) -> Any:
    """Add a calibration version; it becomes the active one."""
    cal = cal_service.add_calibration(db, camera_id, body.model_dump(), who.actor)
    db.commit()
    return cal


@router.get("", response_model=CalibrationList)
def list_calibrations(camera_id: Id, db: DB, _: Reader) -> dict[str, Any]:
    """All versions of this camera's calibration."""
    return {"items": cal_service.list_calibrations(db, camera_id)}


Version = Annotated[int, Path(ge=1, le=10**6)]


@router.get("/compare")
def compare(
    camera_id: Id,
    db: DB,
    _: Reader,
    a: Annotated[int, Query(ge=1, le=10**6, description="first version")],
    b: Annotated[int, Query(ge=1, le=10**6, description="second version")],
    pan: Annotated[float, Query(ge=-3600, le=3600)] = 0.0,
    tilt: Annotated[float, Query(ge=-360, le=360)] = 0.0,
    zoom: Annotated[Real | None, Query(gt=0, le=1e4)] = None,
) -> dict[str, Any]:
    """What differs between two versions and how far it moves ground points at a PTZ state."""
    calibration_compare.check_versions(a, b)
    return calibration_compare.compare(db, camera_id, a, b, pan, tilt, zoom)


@router.get("/{version}", response_model=CalibrationOut)
def get_version(camera_id: Id, version: Version, db: DB, _: Reader) -> Any:
    """One version with its provenance."""
    return cal_service.get_version(db, camera_id, version)


@router.get("/{version}/report.png", response_class=Response)
def report(camera_id: Id, version: Version, db: DB, _: Reader) -> Response:
    """The PNG report of a fitted version (404 for versions entered by hand)."""
    cal = cal_service.get_version(db, camera_id, version)
    if cal.report_png is None:
        raise NotFoundError(f"version {version} was entered by hand and has no report")
    return Response(cal.report_png, media_type="image/png")


@router.post("/{version}/activate", response_model=CalibrationOut)
def activate(camera_id: Id, version: Version, db: DB, who: Admin) -> Any:
    """Make this version the active one again."""
    cal = cal_service.activate(db, camera_id, version, who.actor)
    db.commit()
    return cal
