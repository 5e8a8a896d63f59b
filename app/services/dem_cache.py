"""Per-process cache of stored DEMs: their compressed blobs and the windows decoded from
them, keyed by id and content hash, held within a byte budget (PITWATCH_DEM_CACHE_MB).

A request path reads a window (`get_window`: the cells around a point, decimated from the
blob's overviews when too many) or a whole DEM at a bounded size (`get_overview`); only
`get_grid` decodes a DEM whole, for small DEMs. The compressed blob of a DEM in use is read
from the database once per data directory into a private file cache (GDAL reads only the tiles a
window needs from it), or kept in memory when no such directory can be made.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from affine import Affine
from pyproj import CRS
from rasterio.errors import RasterioError
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.config import get_settings
from app.db.models import Dem, DemBlob
from app.errors import ConflictError, NotFoundError
from app.geo.datums import DatumLink, link_for
from app.geo.dem import DemGrid, grid_from_geotiff, outline, stored_link
from app.geo.dem_store import WindowSpec, plan_window, read_window
from app.geo.errors import GeoError
from app.geo.rasters import open_geotiff
from app.services import dem_files

# most cells of a camera's window (beyond, it is read from a coarser overview, block-averaged
# evenly when none is small enough): 4 M cells, about 92 MB with its caster pyramid
WINDOW_CELLS = 4_000_000
_lock = threading.Lock()
_entries: OrderedDict[tuple[Any, ...], tuple[Any, int]] = OrderedDict()
_held = [0]


def _budget() -> int:
    """The cache's byte budget."""
    return get_settings().dem_cache_mb * 1_048_576


def _get(key: tuple[Any, ...]) -> Any:
    """A cached value (refreshed as most recent), or None."""
    with _lock:
        hit = _entries.get(key)
        if hit is None:
            return None
        _entries.move_to_end(key)
        return hit[0]


def _put(key: tuple[Any, ...], value: Any, nbytes: int) -> Any:
    """Cache a value, dropping the least recently used past the budget (never the newest),
    and any entry of the same DEM under another content hash."""
    budget = _budget()
    with _lock:
        for stale in [k for k in _entries if k[1] == key[1] and k[2] != key[2]]:
            _held[0] -= _entries.pop(stale)[1]
        old = _entries.pop(key, None)
        if old is not None:
            _held[0] -= old[1]
        _entries[key] = (value, nbytes)
        _held[0] += nbytes
        while _held[0] > budget and len(_entries) > 1:
            _held[0] -= _entries.popitem(last=False)[1][1]
    return value


def held_bytes() -> int:
    """Bytes this process's DEM cache holds (blobs and decoded windows)."""
    with _lock:
        return _held[0]


def _sha(session: Session, dem_id: int) -> str:
    """The stored content hash; 404 when there is no such DEM."""
    sha = session.scalar(select(Dem.sha256).where(Dem.id == dem_id))
    if sha is None:
        raise NotFoundError(f"no DEM {dem_id}")
    return sha


def _stale(dem_id: int, exc: GeoError) -> ConflictError:
    """The 409 of a DEM whose stored datum record can no longer be used."""
    return ConflictError(
        f"DEM {dem_id} was stored before datum transformations were recorded, and its "
        f"datum needs one: {exc.message}; upload it again with it"
    )


def _open_stored(source: bytes | Path, record: Any) -> tuple[CRS, DatumLink]:
    """The CRS and datum link of a stored blob (OSError: its file has gone)."""
    with open_geotiff(source, "data") as src:
        crs = CRS.from_wkt(src.crs.to_wkt())
        link = stored_link(crs, record) or link_for(
            crs, *outline(src.transform, (src.height, src.width)), field="file"
        )
    return crs, link


def _stored(
    session: Session, dem_id: int, from_db: bool = False
) -> tuple[str, bytes | Path, CRS, DatumLink]:
    """(sha256, blob, CRS, datum link) of a DEM. The blob is read from the database once
    per data directory into the file cache (`dem_files`; GDAL reads its tiles from there),
    kept in memory when that cannot be used; a cached file that fails its check or to open
    is removed and the blob read from the database again (as with `from_db`). The datum
    record is always the row's."""
    sha = _sha(session, dem_id)
    key = ("blob", dem_id, sha)
    hit = None if from_db else _get(key)
    if hit is not None:
        return hit
    name = f"{dem_id}-{sha}"
    record, size = session.execute(
        select(Dem.datum_transformation, func.length(DemBlob.data))
        .join(DemBlob, DemBlob.dem_id == Dem.id)
        .where(Dem.id == dem_id)
    ).one()
    path = None if from_db else dem_files.spilled(name, int(size), sha, record)
    if path is not None:
        try:
            crs, link = _open_stored(path, record)
        except (OSError, GeoError, RasterioError):
            dem_files.drop(name)  # unreadable: from the database
        else:
            return _put(key, (sha, path, crs, link), 256)
    blob = bytes(session.scalar(select(DemBlob.data).where(DemBlob.dem_id == dem_id)))
    source: bytes | Path = dem_files.spill(name, blob) or blob
    try:
        try:
            crs, link = _open_stored(source, record)
        except (OSError, GeoError, RasterioError):
            if source is blob:
                raise
            dem_files.drop(name)
            source = blob
            crs, link = _open_stored(source, record)
    except GeoError as exc:
        raise _stale(dem_id, exc) from exc
    size = len(source) if isinstance(source, bytes) else 256
    return _put(key, (sha, source, crs, link), size)


def _reading(session: Session, dem_id: int, read: Any) -> Any:
    """`read(stored)` on the DEM's blob, once again from the database when its cached
    file fails (removed or damaged by another process or a temporary-file cleaner): the
    file is then removed and written afresh."""
    stored = _stored(session, dem_id)
    try:
        return read(stored)
    except (OSError, GeoError, RasterioError):
        if not isinstance(stored[1], Path):
            raise
        dem_files.drop(f"{dem_id}-{stored[0]}")
    return read(_stored(session, dem_id, from_db=True))


def get_grid(session: Session, dem_id: int) -> DemGrid:
    """The whole decoded grid of a DEM, loaded once per process and reused (small DEMs;
    request paths use `get_window` or `get_overview`).

    The key includes the stored sha256, so a DEM replaced under the same id (or a deleted
    and re-created one) is decoded afresh rather than served stale.
    """

    def read(stored: tuple[str, bytes | Path, CRS, DatumLink]) -> DemGrid:
        sha, blob, _, link = stored
        key = ("grid", dem_id, sha)
        grid = _get(key)
        if grid is None:
            try:
                grid = grid_from_geotiff(blob, link.record())
            except GeoError as exc:
                if isinstance(blob, Path):
                    raise  # the cached file: `_reading` reads the database's
                raise _stale(dem_id, exc) from exc
            _put(key, grid, grid.heights.nbytes)
        return grid

    return _reading(session, dem_id, read)


def _window(session: Session, dem_id: int, plan: Any) -> DemGrid:
    """The window `plan(src, link) -> WindowSpec` chooses, decoded once per process."""

    def read(stored: tuple[str, bytes | Path, CRS, DatumLink]) -> DemGrid:
        sha, blob, crs, link = stored
        with open_geotiff(blob, "data") as src:
            spec: WindowSpec = plan(src, link)
        key = ("window", dem_id, sha, spec)
        grid = _get(key)
        if grid is None:
            heights, t = read_window(blob, spec)
            grid = _put(key, DemGrid(heights, t, crs, link), heights.nbytes + 256)
        return grid

    return _reading(session, dem_id, read)


def reach_m(max_range_m: float) -> float:
    """The radius a camera's local frame reaches (as `LocalFrame.build`): pass it to
    `get_window` for a camera's window."""
    return max_range_m * 1.02 + 500.0


def get_window(
    session: Session,
    dem_id: int,
    lat: float,
    lon: float,
    radius_m: float,
    max_cells: int = WINDOW_CELLS,
) -> DemGrid:
    """The square window of a DEM around (lat, lon) covering `radius_m`, in the DEM's
    metric CRS, at native resolution or, when that has more than `max_cells` cells, from
    the finest overview that has not (further block-averaged when none is small enough);
    0 x 0 when the square misses the DEM."""

    def plan(src: Any, link: DatumLink) -> WindowSpec:
        x, y = link.from_wgs84(np.array([lon], float), np.array([lat], float))
        crs = src.crs
        unit = crs.linear_units_factor[1] if crs.is_projected else 1.0
        xf, yf = float(np.ravel(x)[0]), float(np.ravel(y)[0])
        return plan_window(src, xf, yf, radius_m / unit, max_cells)

    return _window(session, dem_id, plan)


def get_overview(session: Session, dem_id: int, max_cells: int = 4_194_304) -> DemGrid:
    """The whole extent of a DEM with at most `max_cells` cells (native when it fits)."""

    def plan(src: Any, link: DatumLink) -> WindowSpec:
        t: Affine = src.transform
        cx, cy = t * (src.width / 2, src.height / 2)
        radius = max(src.width * abs(t.a), src.height * abs(t.e))
        return plan_window(src, cx, cy, radius, max_cells)

    return _window(session, dem_id, plan)


def forget(dem_id: int) -> None:
    """Drop a DEM from this process's cache, and its blob from the file cache."""
    with _lock:
        gone = [k for k in _entries if k[1] == dem_id]
        for k in gone:
            _held[0] -= _entries.pop(k)[1]
    dem_files.drop_dem(dem_id)
