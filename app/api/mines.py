"""Licensed mines: CRUD and bulk import."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Query, UploadFile
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Admin, Reader
from app.api.params import (
    DatumFields,
    DatumTransformationOut,
    Geometry,
    Id,
    Paging,
    datum_form,
)
from app.api.schemas import In, ListOf, Out
from app.errors import InvalidError
from app.services import mine_elevations, mine_import
from app.services import mines as mine_service

router = APIRouter(prefix="/mines", tags=["mines"])

_ELEV = "metres in the DEM's vertical datum (not converted)"


class PartElevation(In):
    """One polygon part's own elevation range; a bound left null is the mine's."""

    min_elevation_m: float | None = Field(default=None, description=f"the part's floor, {_ELEV}")
    max_elevation_m: float | None = Field(default=None, description=f"its ceiling, {_ELEV}")


class ElevationFields(In):
    """A licence's elevation range (开采标高), whole and per polygon part."""

    min_elevation_m: float | None = Field(
        default=None, description=f"the licence's floor, {_ELEV}; below it is below_floor"
    )
    max_elevation_m: float | None = Field(
        default=None, description=f"the licence's ceiling, {_ELEV}; above it is above_ceiling"
    )
    vertical_datum: str | None = Field(
        default=None,
        max_length=120,
        description="the licence's vertical datum as it names it, e.g. 1985国家高程基准",
    )
    part_elevations: list[PartElevation | None] | None = Field(
        default=None,
        max_length=10000,
        description="per polygon part of licensed_area in order (a Polygon has one): null "
        "(the mine's range) or the part's own",
    )


class MineIn(DatumFields, ElevationFields):
    """A licensed mine."""

    name: str = Field(min_length=1, max_length=200)
    licence_no: str = Field(min_length=1, max_length=100)
    valid_from: date | None = None
    valid_to: date | None = None
    licensed_area: Geometry
    crs: str = Field(
        default="EPSG:4326",
        min_length=1,
        max_length=20000,
        description="CRS of licensed_area: EPSG code or WKT",
    )
    warning_band_m: float = Field(default=20.0, ge=0, le=10000)
    cross_border_radius_m: float = Field(default=500.0, ge=0, le=100000)
    alarm_inertia: int | None = Field(
        default=None, ge=1, le=1000, description="consecutive detections; default: global"
    )
    alarm_min_dwell_s: float | None = Field(
        default=None, ge=0, le=86400, description="seconds held; default: global"
    )


class MinePatch(DatumFields, ElevationFields):
    """Changes to a mine; fields left out stay as they are."""

    name: str | None = Field(default=None, min_length=1, max_length=200)
    licence_no: str | None = Field(default=None, min_length=1, max_length=100)
    valid_from: date | None = None
    valid_to: date | None = None
    licensed_area: Geometry | None = None
    crs: str | None = Field(default=None, min_length=1, max_length=20000)
    warning_band_m: float | None = Field(default=None, ge=0, le=10000)
    cross_border_radius_m: float | None = Field(default=None, ge=0, le=100000)
    alarm_inertia: int | None = Field(default=None, ge=1, le=1000)
    alarm_min_dwell_s: float | None = Field(default=None, ge=0, le=86400)


class MineOut(Out):
    """A stored mine; `licensed_area` is WGS84 GeoJSON ([lon, lat])."""

    id: int
    name: str
    licence_no: str
    valid_from: date | None
    valid_to: date | None
    licence_valid_today: bool
    licensed_area: dict[str, Any]
    crs: str
    datum_transformation: DatumTransformationOut | None = Field(
        description="how `crs` was transformed to WGS84 and how accurately (null: stored "
        "before transformations were recorded)"
    )
    area_m2: float
    warning_band_m: float
    cross_border_radius_m: float
    alarm_inertia: int | None
    alarm_min_dwell_s: float | None
    min_elevation_m: float | None = Field(description=f"the licence's floor, {_ELEV}")
    max_elevation_m: float | None = Field(description=f"the licence's ceiling, {_ELEV}")
    vertical_datum: str | None = Field(description="the licence's vertical datum, as given")
    vertical_datum_note: str | None = Field(
        description="what the comparison assumes of that datum (the 1985 National Height "
        "Datum: within about a metre of the DEMs', not converted)"
    )
    part_elevations: list[PartElevation | None] | None = Field(
        description="per polygon part of licensed_area: null or the part's own range"
    )
    created_at: datetime
    updated_at: datetime


class ImportOut(Out):
    """What an import did."""

    created: list[int]
    updated: list[int]
    items: list[MineOut]


def mine_out(m: Any) -> MineOut:
    """A MineOut from a row."""
    valid = mine_service.licence_valid_today(m)
    own = ("crs", "licence_valid_today", *mine_elevations.FIELDS, "vertical_datum_note")
    fields = {k: getattr(m, k) for k in MineOut.model_fields if k not in own}
    return MineOut.model_validate(
        {
            **fields,
            **mine_elevations.answer(m),
            "crs": m.source_crs,
            "licence_valid_today": valid,
        }
    )


def _body(model: In) -> dict[str, Any]:
    """The fields a client actually sent, geometry as a plain dict."""
    return model.model_dump(exclude_unset=True)


@router.post("", response_model=MineOut, status_code=201)
def create_mine(body: MineIn, db: DB, who: Admin) -> MineOut:
    """Create a mine; its area is validated strictly and stored in WGS84."""
    data = body.model_dump()
    mine = mine_service.create_mine(db, data, who.actor)
    db.commit()
    return mine_out(mine)


@router.get("", response_model=ListOf[MineOut])
def list_mines(
    db: DB, _: Reader, page: Paging, q: Annotated[str | None, Query(max_length=200)] = None
) -> dict[str, Any]:
    """Mines, optionally those whose name or licence number contains `q`."""
    items, nxt = mine_service.list_mines(db, page.cursor, page.limit, q)
    return {"items": [mine_out(m) for m in items], "next_cursor": nxt}


@router.get("/{mine_id}", response_model=MineOut)
def get_mine(mine_id: Id, db: DB, _: Reader) -> MineOut:
    """One mine."""
    return mine_out(mine_service.get_mine(db, mine_id))


@router.put("/{mine_id}", response_model=MineOut)
def update_mine(mine_id: Id, body: MinePatch, db: DB, who: Admin) -> MineOut:
    """Change a mine."""
    mine = mine_service.update_mine(db, mine_id, _body(body), who.actor)
    db.commit()
    return mine_out(mine)


@router.delete("/{mine_id}", status_code=204)
def delete_mine(mine_id: Id, db: DB, who: Admin) -> Response:
    """Delete a mine."""
    mine_service.delete_mine(db, mine_id, who.actor)
    db.commit()
    return Response(status_code=204)


@router.post("/import", response_model=ImportOut, status_code=201)
def import_mines(
    db: DB,
    who: Admin,
    file: Annotated[UploadFile, File(description="GeoJSON FeatureCollection or CSV")],
    datum: Annotated[dict[str, Any], Depends(datum_form)],
    crs: Annotated[str | None, Form(max_length=20000)] = None,
    on_conflict: Annotated[str, Form(pattern="^(error|update)$")] = "error",
    xy_order: Annotated[
        str, Form(pattern="^(easting_northing|northing_easting)$")
    ] = "easting_northing",
) -> ImportOut:
    """Import many mines at once; all or nothing."""
    try:
        text = file.file.read().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidError("file is not UTF-8 text", ["body", "file"]) from exc
    done = mine_import.import_mines(
        db, text, file.filename or "", crs or None, on_conflict, xy_order, who.actor, datum
    )
    db.commit()
    return ImportOut(
        created=[m.id for m, how in done if how == "created"],
        updated=[m.id for m, how in done if how == "updated"],
        items=[mine_out(m) for m, _ in done],
    )
