"""Calibration versions of a camera."""

from __future__ import annotations

import itertools
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path
from pydantic import Field, model_validator

from app.api.deps import DB, Admin, Reader
from app.api.schemas import In, Out
from app.services import calibrations as cal_service

router = APIRouter(prefix="/cameras/{camera_id}/calibrations", tags=["calibration"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
Focal = Annotated[float, Field(gt=1.0, le=1e7)]
Centre = Annotated[float, Field(ge=-1e5, le=1e5)]
Dist = Annotated[list[Annotated[float, Field(ge=-1e3, le=1e3)]], Field(min_length=0, max_length=5)]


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

    zoom: float = Field(gt=0, le=1e4)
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
        zooms = [s.zoom for s in self.stops]
        if any(b <= a for a, b in itertools.pairwise(zooms)):
            raise ValueError("stops must have strictly increasing zoom")
        return self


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

    intrinsics: Annotated[LinearZoom | ZoomTable, Field(discriminator="model")]
    mount: MountIn = Field(default_factory=MountIn)
    refraction_k: float = Field(default=0.13, ge=-1.0, le=1.0)
    pixel_sigma_px: float = Field(default=1.0, gt=0, le=1000)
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


@router.post("/{version}/activate", response_model=CalibrationOut)
def activate(
    camera_id: Id, version: Annotated[int, Path(ge=1, le=10**6)], db: DB, who: Admin
) -> Any:
    """Make this version the active one again."""
    cal = cal_service.activate(db, camera_id, version, who.actor)
    db.commit()
    return cal
