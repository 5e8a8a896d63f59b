"""Excavated volumes per mine between two surveys, and their difference map."""

from __future__ import annotations

import json
from datetime import datetime
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, Query
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Reader
from app.api.params import ID_MAX, Id
from app.api.schemas import Out
from app.geo.volume_png import colour_scale
from app.geo.volumes import RegionVolumes
from app.services import volumes as volume_service

router = APIRouter(prefix="/mines", tags=["mines"])

LayerId = Annotated[
    int | None, Query(ge=1, le=ID_MAX, description="a DEM id (default: see the route)")
]
Noise = Annotated[
    float,
    Query(ge=0, le=100, allow_inf_nan=False, description="level of detection, metres of |change|"),
]


class LayerOut(Out):
    """One of the two compared layers."""

    dem_id: int
    name: str
    base_dem_id: int | None = Field(description="null: the stack's base DEM")
    surveyed_at: datetime | None


class RegionOut(Out):
    """What moved in one region (cells whose |change| exceeds the noise threshold)."""

    cut_m3: float
    fill_m3: float
    changed_area_m2: float
    area_m2: float = Field(description="the region's ground area")
    covered_area_m2: float = Field(description="of it, where both surfaces have data")
    median_dz_m: float | None = Field(
        description="median of after - before over the covered cells (a datum or bias check)"
    )


class BelowFloorOut(Out):
    """Volume removed below the licence floor, inside the licence."""

    cut_m3: float


class VolumesOut(Out):
    """Volumes of a mine between two layers of a terrain stack."""

    mine_id: int
    before: LayerOut
    after: LayerOut
    crs: str = Field(description="the common grid's CRS (the finer DEM's)")
    resolution_m: float
    noise_threshold_m: float
    inside: RegionOut
    outside: RegionOut = Field(description="outside the licence, within cross_border_radius_m")
    below_floor: BelowFloorOut | None = Field(description="null: the licence has no floor")
    floor_m: float | None = Field(description="the mine's min_elevation_m")
    part_floors_m: list[float | None] = Field(description="the floor used per licence part")
    vertical_datum: str | None = Field(
        description="the licence's vertical datum as recorded; heights are not converted"
    )
    png: str = Field(description="the difference map (red cut, blue fill)")
    png_bounds_wgs84: list[float] = Field(description="[west, south, east, north]")
    png_scale_m: float = Field(description="|change| drawn at full colour")


def _layer(dem: object) -> LayerOut:
    """A LayerOut from a Dem row."""
    return LayerOut(
        dem_id=dem.id,  # type: ignore[attr-defined]
        name=dem.name,  # type: ignore[attr-defined]
        base_dem_id=dem.base_dem_id,  # type: ignore[attr-defined]
        surveyed_at=dem.surveyed_at,  # type: ignore[attr-defined]
    )


def _region(r: RegionVolumes) -> RegionOut:
    """A RegionOut rounded to sensible digits."""
    return RegionOut(
        cut_m3=round(r.cut_m3, 2),
        fill_m3=round(r.fill_m3, 2),
        changed_area_m2=round(r.changed_area_m2, 2),
        area_m2=round(r.area_m2, 2),
        covered_area_m2=round(r.covered_area_m2, 2),
        median_dz_m=None if r.median_dz_m is None else round(r.median_dz_m, 3),
    )


@router.get("/{mine_id}/volumes", response_model=VolumesOut)
def mine_volumes(
    mine_id: Id,
    db: DB,
    _: Reader,
    before: LayerId = None,
    after: LayerId = None,
    noise_m: Noise = 0.5,
) -> VolumesOut:
    """Cut and fill between two layers inside the licence, outside it within the
    cross-border radius, and below its floor. Defaults: after = the newest survey patch
    covering the mine, before = the next older layer of its stack (the base counts)."""
    mv = volume_service.mine_volumes(db, mine_id, before, after, noise_m)
    r = mv.result
    query = urlencode({"before": mv.before.id, "after": mv.after.id, "noise_m": noise_m})
    return VolumesOut(
        mine_id=mine_id,
        before=_layer(mv.before),
        after=_layer(mv.after),
        crs=r.grid.crs.name,
        resolution_m=r.grid.resolution_m,
        noise_threshold_m=noise_m,
        inside=_region(r.inside),
        outside=_region(r.outside),
        below_floor=None
        if r.below_floor_cut_m3 is None
        else BelowFloorOut(cut_m3=round(r.below_floor_cut_m3, 2)),
        floor_m=getattr(mv.mine, "min_elevation_m", None),
        part_floors_m=mv.part_floors_m,
        vertical_datum=getattr(mv.mine, "vertical_datum", None),
        png=f"/api/v1/mines/{mine_id}/volumes.png?{query}",
        png_bounds_wgs84=[round(b, 7) for b in r.grid.bounds_wgs84()],
        png_scale_m=round(colour_scale(r), 3),
    )


@router.get(
    "/{mine_id}/volumes.png",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {}},
            "description": "RGBA PNG on a Web Mercator grid; bounds in X-Bounds-WGS84",
        }
    },
)
def mine_volumes_png(
    mine_id: Id,
    db: DB,
    _: Reader,
    before: LayerId = None,
    after: LayerId = None,
    noise_m: Noise = 0.5,
) -> Response:
    """The difference map (red cut, blue fill, licence outline); header X-Bounds-WGS84 =
    [west, south, east, north], X-Scale-M = the |change| drawn at full colour."""
    _, png, bounds, scale = volume_service.volume_png(db, mine_id, before, after, noise_m)
    return Response(
        png,
        media_type="image/png",
        headers={
            "X-Bounds-WGS84": json.dumps([round(b, 7) for b in bounds]),
            "X-Scale-M": f"{scale:.3f}",
            "Cache-Control": "private, max-age=300",
        },
    )
