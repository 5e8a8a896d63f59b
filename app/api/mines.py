"""Licensed mines: CRUD and bulk import."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Query, UploadFile
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse, Response
from pydantic import Field

from app.api.deps import DB, Admin, Reader
from app.api.params import (
    DatumFields,
    DatumTransformationOut,
    Geometry,
    Id,
    Line,
    Paging,
    datum_form,
)
from app.api.schemas import In, ListOf, Out
from app.services import mine_elevations, mine_export, mine_file_import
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

    name: Line = Field(min_length=1, max_length=200)
    licence_no: Line = Field(min_length=1, max_length=100)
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
    suspected_excavator_alarms: bool = Field(
        default=False,
        description="judge a truck track hinted suspected_excavator (standing 10 minutes "
        "inside a licence) as an excavator in the alarm rule; false: the hint is only reported",
    )


class MinePatch(DatumFields, ElevationFields):
    """Changes to a mine; fields left out stay as they are."""

    name: Line | None = Field(default=None, min_length=1, max_length=200)
    licence_no: Line | None = Field(default=None, min_length=1, max_length=100)
    valid_from: date | None = None
    valid_to: date | None = None
    licensed_area: Geometry | None = None
    crs: str | None = Field(default=None, min_length=1, max_length=20000)
    warning_band_m: float | None = Field(default=None, ge=0, le=10000)
    cross_border_radius_m: float | None = Field(default=None, ge=0, le=100000)
    alarm_inertia: int | None = Field(default=None, ge=1, le=1000)
    alarm_min_dwell_s: float | None = Field(default=None, ge=0, le=86400)
    suspected_excavator_alarms: bool | None = None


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
    suspected_excavator_alarms: bool = Field(
        description="a truck hinted suspected_excavator is judged as an excavator"
    )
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
    format: str = Field(description="shapefile, gpkg, kml, kmz, geojson or csv")
    encoding: str = Field(description="the attribute encoding read with")
    mapping: dict[str, str | None] = Field(description="mine field → the column read")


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


_EXPORT_TYPES = {"gpkg": "application/geopackage+sqlite3", "shp": "application/zip"}


@router.get(
    "/export",
    response_class=Response,
    responses={
        200: {
            "content": {t: {} for t in _EXPORT_TYPES.values()},
            "description": "layers mines and zones: a GeoPackage, or a zip of mines.shp and "
            "zones.shp with .prj and .cpg",
        }
    },
)
def export_mines(
    db: DB,
    _: Reader,
    format: Annotated[str, Query(pattern="^(gpkg|shp)$")] = "gpkg",
    encoding: Annotated[
        str, Query(pattern="^(UTF-8|GBK|GB18030)$", description="Shapefile attribute encoding")
    ] = "UTF-8",
    crs: Annotated[
        str | None,
        Query(max_length=20000, description="default: the rows' common CRS, else EPSG:4326"),
    ] = None,
) -> Response:
    """Mines and restricted zones for a GIS: GeoPackage or Shapefile (GBK option)."""
    data, filename = mine_export.export(db, format, encoding, crs)
    return Response(
        data,
        media_type=_EXPORT_TYPES[format],
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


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


class ImportPreviewMine(Out):
    """One mine as an import would store it."""

    name: str
    licence_no: str
    valid_from: date | None
    valid_to: date | None
    min_elevation_m: float | None
    max_elevation_m: float | None
    area_m2: float = Field(description="geodesic area, m²")
    bbox: list[float] = Field(description="WGS84 [min lon, min lat, max lon, max lat]")
    parts: int = Field(description="polygon parts of the licensed area")
    action: str = Field(description="created or updated (on_conflict=update)")


class ImportPreviewOut(Out):
    """What an import would do (dry_run=true); nothing was stored."""

    format: str = Field(description="shapefile, gpkg, kml, kmz, geojson or csv")
    layers: list[str]
    encoding: str = Field(description="the attribute encoding read with")
    crs: str | None = Field(description="the CRS the coordinates were read in")
    columns: list[str] = Field(description="the file's attribute columns")
    mapping: dict[str, str | None] = Field(description="mine field → the column read")
    guessed: list[str] = Field(description="the fields whose column was guessed")
    feature_count: int = Field(description="polygon features read")
    skipped_features: int = Field(description="features without an area (points, lines)")
    mine_count: int
    features: list[ImportPreviewMine] = Field(description="the first 10 mines")


_FILE_DOC = "Shapefile (zip), GeoPackage, KML, KMZ, GeoJSON FeatureCollection or CSV"


@router.post(
    "/import",
    response_model=ImportOut,
    status_code=201,
    responses={200: {"model": ImportPreviewOut, "description": "dry_run=true: a preview"}},
)
def import_mines(
    db: DB,
    who: Admin,
    file: Annotated[UploadFile, File(description=_FILE_DOC)],
    datum: Annotated[dict[str, Any], Depends(datum_form)],
    crs: Annotated[str | None, Form(max_length=20000)] = None,
    on_conflict: Annotated[str, Form(pattern="^(error|update)$")] = "error",
    xy_order: Annotated[
        str, Form(pattern="^(easting_northing|northing_easting)$")
    ] = "easting_northing",
    format: Annotated[
        str | None,
        Form(pattern="^(shapefile|gpkg|kml|kmz|geojson|csv)$", description="default: detected"),
    ] = None,
    encoding: Annotated[
        str | None, Form(max_length=40, description="attribute encoding; default: .cpg, detected")
    ] = None,
    layer: Annotated[str | None, Form(max_length=200, description="default: mines, or all")] = None,
    mapping: Annotated[
        str | None,
        Form(max_length=4000, description='JSON: mine field → column, e.g. {"name": "矿山名称"}'),
    ] = None,
    dry_run: Annotated[bool, Form(description="preview only; store nothing")] = False,
) -> Any:
    """Import many mines at once; all or nothing; dry_run previews."""
    opts = mine_file_import.ImportOptions(
        crs or None, on_conflict, xy_order, format, encoding or None, layer, mapping, dry_run
    )
    done, info = mine_file_import.import_upload(
        db, file.file.read(), file.filename or "", opts, who.actor, datum
    )
    if dry_run:
        body = ImportPreviewOut.model_validate(info)
        return JSONResponse(jsonable_encoder(body), status_code=200)
    db.commit()
    return ImportOut(
        created=[m.id for m, how in done if how == "created"],
        updated=[m.id for m, how in done if how == "updated"],
        items=[mine_out(m) for m, _ in done],
        format=info["format"],
        encoding=info["encoding"],
        mapping=info["mapping"],
    )
