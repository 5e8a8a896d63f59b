"""Per-process cache of decoded DEM grids, keyed by id and content hash."""

from __future__ import annotations

import threading
from collections import OrderedDict

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Dem
from app.errors import ConflictError, NotFoundError
from app.geo.dem import DemGrid, grid_from_geotiff
from app.geo.errors import GeoError

_MAX = 8
_lock = threading.Lock()
_grids: OrderedDict[tuple[int, str], DemGrid] = OrderedDict()


def get_grid(session: Session, dem_id: int) -> DemGrid:
    """The decoded grid of a DEM, loaded once per process and reused.

    The key includes the stored sha256, so a DEM replaced under the same id (or a deleted
    and re-created one) is decoded afresh rather than served stale.
    """
    sha = session.scalar(select(Dem.sha256).where(Dem.id == dem_id))
    if sha is None:
        raise NotFoundError(f"no DEM {dem_id}")
    key = (dem_id, sha)
    with _lock:
        grid = _grids.get(key)
        if grid is not None:
            _grids.move_to_end(key)
            return grid
    blob, link = session.execute(
        select(Dem.data, Dem.datum_transformation).where(Dem.id == dem_id)
    ).one()
    try:
        grid = grid_from_geotiff(blob, link)
    except GeoError as exc:
        raise ConflictError(
            f"DEM {dem_id} was stored before datum transformations were recorded, and its "
            f"datum needs one: {exc.message}; upload it again with it"
        ) from exc
    with _lock:
        for stale in [k for k in _grids if k[0] == dem_id]:
            del _grids[stale]
        _grids[key] = grid
        while len(_grids) > _MAX:
            _grids.popitem(last=False)
    return grid


def forget(dem_id: int) -> None:
    """Drop a DEM from this process's cache."""
    with _lock:
        for k in [k for k in _grids if k[0] == dem_id]:
            del _grids[k]
