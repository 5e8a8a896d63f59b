"""DEM use cases: import a GeoTIFF, describe it, render its hillshade, delete it."""

from __future__ import annotations

import shutil
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import delete_audited, get_or_404, page_of
from app.db.models import Camera, Dem, DemBlob
from app.errors import ConflictError, InvalidError
from app.geo.crs import crs_label
from app.geo.dem import prepare_dem
from app.geo.dem_store import content_sha256
from app.geo.errors import GeoError
from app.geo.hillshade import hillshade_png
from app.services import dem_cache, dem_files
from app.services.datums import max_error_m, site_from_request

_png_lock = threading.Lock()
_pngs: OrderedDict[tuple[int, str], tuple[bytes, list[float]]] = OrderedDict()


@contextmanager
def _source(data: bytes | BinaryIO) -> Iterator[bytes | Path]:
    """Bytes as they are; a file (an upload Starlette spooled) copied in chunks to a
    private temporary file, so that GDAL reads it from disk rather than from a copy in
    memory."""
    if isinstance(data, bytes | bytearray | memoryview):
        yield bytes(data)
        return
    with tempfile.TemporaryDirectory(prefix="pitwatch-upload-") as tmp:
        path = Path(tmp) / "upload.tif"
        data.seek(0)
        with path.open("wb") as out:
            shutil.copyfileobj(data, out, 1_048_576)
        yield path


def create_dem(
    session: Session,
    name: str,
    data: bytes | BinaryIO,
    filename: str | None,
    nodata: float | None,
    actor: str,
    height_sigma_m: float = 5.0,
    datum: dict[str, object] | None = None,
    max_cells: int | None = None,
) -> Dem:
    """Store an uploaded GeoTIFF (bytes or a file object) as a metric DEM, a tiled,
    compressed COG with overviews, with its datum transformation to WGS84 (refused past
    `max_cells` cells before its pixels are read). `sha256` is that of the stored blob
    followed by its datum record (`content_sha256`): caches keyed by it see either change."""
    if not name.strip():
        raise InvalidError("name must not be empty", ["body", "name"])
    site = site_from_request(session, datum or {})
    try:
        with _source(data) as src:
            prep = prepare_dem(src, nodata, site, max_error_m(), max_cells)
    except GeoError as exc:
        raise InvalidError(exc.message, ["body", exc.field or "file"]) from exc
    facts = prep.facts
    crs = prep.crs
    record = prep.link.record()
    dem = Dem(
        name=name.strip(),
        source_filename=(filename or "")[:255] or None,
        source_crs=prep.source_crs,
        crs_wkt=crs.to_wkt(),
        crs_name=crs_label(crs),
        epsg=crs.to_epsg(),
        resampled=prep.resampled,
        sha256=content_sha256(prep.blob, record),
        datum_transformation=record,
        height_sigma_m=height_sigma_m,
        **facts,
    )
    session.add(dem)
    session.flush()
    session.add(DemBlob(dem_id=dem.id, data=prep.blob))
    # the data directory's file cache has it once the transaction commits (a refused or
    # rolled-back upload leaves no file)
    dem_files.spill_on_commit(session, f"{dem.id}-{dem.sha256}", prep.blob)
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
    """Delete a DEM no camera uses, with its survey patches (the foreign key cascades)."""
    dem = get_dem(session, dem_id)
    patches = list(session.scalars(select(Dem.id).where(Dem.base_dem_id == dem_id)))
    users = session.scalars(select(Camera.id).where(Camera.dem_id.in_([dem_id, *patches]))).all()
    if users:
        raise ConflictError(f"DEM {dem_id} (or a survey of it) is used by cameras {list(users)}")
    delete_audited(session, dem, actor, "dem.delete", "dem", {"name": dem.name, "surveys": patches})
    for gone in (dem_id, *patches):
        dem_cache.forget(gone)


def hillshade(session: Session, dem_id: int) -> tuple[bytes, list[float]]:
    """The shaded-relief PNG of a DEM and its WGS84 bounds, cached per process."""
    dem = get_dem(session, dem_id)
    key = (dem_id, dem.sha256)
    with _png_lock:
        if key in _pngs:
            return _pngs[key]
    result = hillshade_png(dem_cache.get_overview(session, dem_id))
    with _png_lock:
        _pngs[key] = result
        while len(_pngs) > 16:
            _pngs.popitem(last=False)
    return result


def list_dems(session: Session, cursor: str | None, limit: int) -> tuple[list[Dem], str | None]:
    """One page of DEMs."""
    return page_of(session, Dem, cursor, limit)
