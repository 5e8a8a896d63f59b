"""Terrain stacks: survey patches of a base DEM, and the layers a camera's caster uses."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Query, UploadFile
from pydantic import Field

from app.api.deps import DB, Admin, Reader, get_settings
from app.api.params import Id, Instant, datum_form
from app.api.schemas import DemFacts, Out
from app.config import Settings
from app.errors import InvalidError
from app.services import terrain as terrain_service
from app.services import terrain_report
from app.services.dems import get_dem

router = APIRouter(tags=["terrain"])


class SurveyOut(DemFacts):
    """A survey patch (a DEM row with its base and survey time)."""

    id: int
    name: str
    base_dem_id: int
    surveyed_at: datetime
    source_filename: str | None
    crs: str
    epsg: int | None
    sha256: str
    created_at: datetime


class SurveyList(Out):
    """A base DEM's survey patches, newest first."""

    base_dem_id: int
    items: list[SurveyOut]


class BaseLayerOut(Out):
    """The base DEM of a terrain stack."""

    dem_id: int
    name: str
    crs: str
    resolution_m: list[float]
    bounds_wgs84: list[float]


class PatchLayerOut(Out):
    """A survey patch in force."""

    dem_id: int
    name: str
    surveyed_at: datetime
    resolution_m: list[float]
    bounds_wgs84: list[float]
    in_window: bool = Field(description="its data reaches the camera's window")


class CompositeOut(Out):
    """The grid the caster uses in the camera's window."""

    composed: bool = Field(description="false: no patch reaches the window, the base alone")
    resampled: bool = Field(description="the base was resampled to a patch's finer cells")
    resolution_m: list[float]
    width: int
    height: int
    cells: int


class WindowOut(Out):
    """The square around the camera within its max_range_m."""

    latitude: float
    longitude: float
    radius_m: float
    bounds_wgs84: list[float]


class TerrainOut(Out):
    """Which terrain layers are in force for a camera at a time."""

    camera_id: int
    at: datetime | None = Field(description="the time asked for; null = now (newest layers)")
    base: BaseLayerOut
    patches: list[PatchLayerOut] = Field(description="oldest first: a newer one lies over")
    composite: CompositeOut
    window: WindowOut


def _survey(dem: Any) -> SurveyOut:
    """A SurveyOut from a row."""
    fields = {k: getattr(dem, k) for k in SurveyOut.model_fields if k != "crs"}
    return SurveyOut.model_validate({**fields, "crs": dem.crs_name})


@router.post("/dems/{dem_id}/surveys", response_model=SurveyOut, status_code=201)
def upload_survey(
    dem_id: Id,
    db: DB,
    who: Admin,
    settings: Annotated[Settings, Depends(get_settings)],
    file: Annotated[UploadFile, File(description="a single-band GeoTIFF of heights, any CRS")],
    datum: Annotated[dict[str, Any], Depends(datum_form)],
    name: Annotated[str, Form(min_length=1, max_length=200)],
    surveyed_at: Annotated[Instant, Form(description="when it was flown, with its offset")],
    nodata: Annotated[float | None, Form(description="height value meaning no data")] = None,
    height_sigma_m: Annotated[float, Form(gt=0, le=1000, description="1-sigma height error")] = 5.0,
) -> SurveyOut:
    """Store a survey patch (e.g. a drone DEM) of a base DEM, imported as POST /dems does.

    From `surveyed_at` on, a camera on the base casts on the patch where it has data,
    blended into the base over a few cells at its edge."""
    if nodata is not None and not math.isfinite(nodata):
        raise InvalidError("nodata must be a finite number", ["body", "nodata"])
    dem = terrain_service.create_survey(
        db,
        dem_id,
        name,
        file.file,
        file.filename,
        nodata,
        who.actor,
        surveyed_at,
        settings.max_future_s,
        height_sigma_m,
        datum,
        settings.max_dem_cells,
    )
    db.commit()
    return _survey(dem)


@router.get("/dems/{dem_id}/surveys", response_model=SurveyList)
def list_surveys(dem_id: Id, db: DB, _: Reader) -> dict[str, Any]:
    """A base DEM's survey patches, newest first."""
    get_dem(db, dem_id)
    items = terrain_service.patches_of(db, dem_id)
    return {"base_dem_id": dem_id, "items": [_survey(d) for d in items]}


@router.get("/cameras/{camera_id}/terrain", response_model=TerrainOut)
def camera_terrain(
    camera_id: Id,
    db: DB,
    _: Reader,
    at: Annotated[Instant | None, Query(description="ISO 8601 with offset; default now")] = None,
) -> dict[str, Any]:
    """The terrain layers in force for the camera (now, or at `at`) and the composite grid
    its caster uses in its window."""
    return terrain_report.camera_terrain(db, camera_id, at)
