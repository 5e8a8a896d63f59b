"""DEM upload, description, hillshade and deletion."""

from __future__ import annotations

import json
import math
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, UploadFile
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Admin, Reader, get_settings
from app.api.params import DatumTransformationOut, Id, Paging, datum_form
from app.api.schemas import DemFacts, ListOf
from app.config import Settings
from app.errors import InvalidError
from app.services import dems as dem_service

router = APIRouter(prefix="/dems", tags=["dems"])


class DemOut(DemFacts):
    """What PitWatch knows of a stored DEM."""

    id: int
    name: str
    source_filename: str | None
    crs: str
    crs_wkt: str
    epsg: int | None
    datum_transformation: DatumTransformationOut | None = Field(
        description="the transformation between the DEM's CRS and WGS84, and its accuracy"
    )
    sha256: str
    base_dem_id: int | None = Field(
        default=None, description="set: a survey patch of that base DEM (issue 19)"
    )
    surveyed_at: datetime | None = Field(default=None, description="when a patch was flown")
    created_at: datetime


def _out(dem: Any) -> DemOut:
    """A DemOut from a row."""
    return DemOut.model_validate(
        {**{k: getattr(dem, k) for k in DemOut.model_fields if k != "crs"}, "crs": dem.crs_name}
    )


@router.post("", response_model=DemOut, status_code=201)
def upload_dem(
    db: DB,
    who: Admin,
    settings: Annotated[Settings, Depends(get_settings)],
    file: Annotated[UploadFile, File(description="a single-band GeoTIFF of heights")],
    datum: Annotated[dict[str, Any], Depends(datum_form)],
    name: Annotated[str, Form(min_length=1, max_length=200)],
    nodata: Annotated[float | None, Form(description="height value meaning no data")] = None,
    height_sigma_m: Annotated[float, Form(gt=0, le=1000, description="1-sigma height error")] = 5.0,
) -> DemOut:
    """Store a GeoTIFF DEM; one in degrees is resampled to the UTM zone of its centre.

    Only GeoTIFF is read, self-contained (no other file or URL is ever opened), and at most
    PITWATCH_MAX_DEM_CELLS cells as its header declares."""
    if nodata is not None and not math.isfinite(nodata):
        raise InvalidError("nodata must be a finite number", ["body", "nodata"])
    dem = dem_service.create_dem(
        db,
        name,
        file.file,
        file.filename,
        nodata,
        who.actor,
        height_sigma_m,
        datum,
        settings.max_dem_cells,
    )
    db.commit()
    return _out(dem)


@router.get("", response_model=ListOf[DemOut])
def list_dems(db: DB, _: Reader, page: Paging) -> dict[str, Any]:
    """All DEMs."""
    items, nxt = dem_service.list_dems(db, page.cursor, page.limit)
    return {"items": [_out(d) for d in items], "next_cursor": nxt}


@router.get("/{dem_id}", response_model=DemOut)
def get_dem(dem_id: Id, db: DB, _: Reader) -> DemOut:
    """One DEM."""
    return _out(dem_service.get_dem(db, dem_id))


@router.delete("/{dem_id}", status_code=204)
def delete_dem(dem_id: Id, db: DB, who: Admin) -> Response:
    """Delete a DEM that no camera uses."""
    dem_service.delete_dem(db, dem_id, who.actor)
    db.commit()
    return Response(status_code=204)


@router.get(
    "/{dem_id}/hillshade.png",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {}},
            "description": "RGBA PNG on a Web Mercator grid; bounds in X-Bounds-WGS84",
        }
    },
)
def hillshade(dem_id: Id, db: DB, _: Reader) -> Response:
    """Shaded relief of the DEM; header X-Bounds-WGS84 = [west, south, east, north]."""
    png, bounds = dem_service.hillshade(db, dem_id)
    return Response(
        png,
        media_type="image/png",
        headers={
            "X-Bounds-WGS84": json.dumps([round(b, 7) for b in bounds]),
            "Cache-Control": "private, max-age=3600",
        },
    )
