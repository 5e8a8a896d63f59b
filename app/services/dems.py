"""DEM use cases: import a GeoTIFF, describe it, render its hillshade, delete it."""

from __future__ import annotations

import threading
from collections import OrderedDict

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import delete_audited, get_or_404, page_of
from app.db.models import Camera, Dem
from app.errors import ConflictError, InvalidError
from app.geo.crs import crs_label
from app.geo.dem import describe, prepare_dem
from app.geo.errors import GeoError
from app.geo.hillshade import hillshade_png
from app.services import dem_cache
from app.services.datums import max_error_m, site_from_request

_png_lock = threading.Lock()
_pngs: OrderedDict[tuple[int, str], tuple[bytes, list[float]]] = OrderedDict()


def create_dem(
    session: Session,
    name: str,
    data: bytes,
    filename: str | None,
    nodata: float | None,
    actor: str,
    height_sigma_m: float = 5.0,
    datum: dict[str, object] | None = None,
    max_cells: int | None = None,
) -> Dem:
    """Store an uploaded GeoTIFF as a metric DEM with its datum transformation to WGS84
    (refused past `max_cells` cells before its pixels are read)."""
    if not name.strip():
        raise InvalidError("name must not be empty", ["body", "name"])
    site = site_from_request(session, datum or {})
    try:
        prep = prepare_dem(data, nodata, site, max_error_m(), max_cells)
    except GeoError as exc:
        raise InvalidError(exc.message, ["body", exc.field or "file"]) from exc
    facts = describe(prep.grid)
    crs = prep.grid.crs
    dem = Dem(
        name=name.strip(),
        source_filename=(filename or "")[:255] or None,
        source_crs=prep.source_crs,
        crs_wkt=crs.to_wkt(),
        crs_name=crs_label(crs),
        epsg=crs.to_epsg(),
        resampled=prep.resampled,
        sha256=prep.sha256,
        data=prep.blob,
        datum_transformation=prep.grid.link.record(),
        height_sigma_m=height_sigma_m,
        **facts,
    )
    session.add(dem)
    session.flush()
    audit.record(
        session,
        actor,
        "dem.create",
        "dem",
        dem.id,
        {"name": dem.name, "crs": dem.crs_name, "size": [dem.width, dem.height]},
    )
    return dem


def get_dem(session: Session, dem_id: int) -> Dem:
    """A DEM's row (without its blob)."""
    return get_or_404(session, Dem, dem_id, "DEM")


def delete_dem(session: Session, dem_id: int, actor: str) -> None:
    """Delete a DEM no camera uses."""
    dem = get_dem(session, dem_id)
    users = session.scalars(select(Camera.id).where(Camera.dem_id == dem_id)).all()
    if users:
        raise ConflictError(f"DEM {dem_id} is used by cameras {list(users)}")
    delete_audited(session, dem, actor, "dem.delete", "dem", {"name": dem.name})
    dem_cache.forget(dem_id)


def hillshade(session: Session, dem_id: int) -> tuple[bytes, list[float]]:
    """The shaded-relief PNG of a DEM and its WGS84 bounds, cached per process."""
    dem = get_dem(session, dem_id)
    key = (dem_id, dem.sha256)
    with _png_lock:
        if key in _pngs:
            return _pngs[key]
    result = hillshade_png(dem_cache.get_grid(session, dem_id))
    with _png_lock:
        _pngs[key] = result
        while len(_pngs) > 16:
            _pngs.popitem(last=False)
    return result


def list_dems(session: Session, cursor: str | None, limit: int) -> tuple[list[Dem], str | None]:
    """One page of DEMs."""
    return page_of(session, Dem, cursor, limit)
