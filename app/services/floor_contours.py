"""Licence floors in the camera picture (issue 19): the terrain's contour at each licence
part's floor (`min_elevation_m`, the part's own else the mine's) inside that part, on the
view's terrain (its DEM window with the survey patches in force at the view's `at`), projected like
the licence boundaries. Lines on the ground are cached per process by terrain and mine
version."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy.orm import Session

from app.db.models import Dem, Mine
from app.geo.contours import floor_contour_lonlat
from app.geo.dem import DemGrid
from app.geo.overlay import polygon_overlay
from app.geo.rings import geojson_polygons
from app.rules import elevations
from app.services import terrain

if TYPE_CHECKING:
    from app.services.views import View

_lock = threading.Lock()
_lines: OrderedDict[tuple[Any, ...], list[tuple[int, float, list[np.ndarray]]]] = OrderedDict()


def _grid(session: Session, v: View) -> tuple[DemGrid, tuple[Any, ...]] | None:
    """The view's terrain grid (its site's: the layers in force at the view's `at`) and its
    identity."""
    dem = session.get(Dem, v.camera.dem_id)
    if dem is None:
        return None
    patches = terrain.patches_at(session, dem, v.at)  # the layers the site was built on
    grid = v.site.frame.grid  # the site's own terrain: its composite, else the DEM window
    key = (
        dem.sha256,
        tuple((p.id, p.sha256) for p in patches),
        tuple(grid.transform)[:6],
        grid.shape,
    )
    return grid, key


def floor_lines(grid: DemGrid, mine: Mine) -> list[tuple[int, float, list[np.ndarray]]]:
    """(part index, floor, lon/lat polylines) of each part of the licence with a floor."""
    polys = geojson_polygons(mine.licensed_area)
    ranges = elevations.part_ranges(
        mine.min_elevation_m, mine.max_elevation_m, mine.part_elevations, len(polys)
    )
    out = []
    for i, (rings, (floor, _)) in enumerate(zip(polys, ranges, strict=True)):
        if floor is not None and grid.shape[0] >= 2 and grid.shape[1] >= 2:
            out.append((i, floor, floor_contour_lonlat(grid, floor, rings)))
    return out


def _cached(
    key: tuple[Any, ...], grid: DemGrid, mine: Mine
) -> list[tuple[int, float, list[np.ndarray]]]:
    """floor_lines, once per terrain and mine version."""
    with _lock:
        if key in _lines:
            _lines.move_to_end(key)
            return _lines[key]
    got = floor_lines(grid, mine)
    with _lock:
        _lines[key] = got
        while len(_lines) > 256:
            _lines.popitem(last=False)
    return got


def overlay_items(session: Session, v: View) -> list[dict[str, Any]]:
    """`floor_contour` overlay items of the camera's mines that have a floor: {kind, id (the
    mine), mine_id, name, part, elevation_m, polylines}."""
    mines = [m for m in v.camera.mines if m.min_elevation_m is not None or m.part_elevations]
    if not mines:
        return []
    got = _grid(session, v)
    if got is None:
        return []
    grid, terrain_key = got
    items = []
    for m in mines:
        key = (*terrain_key, m.id, m.updated_at)
        for part, floor, lines in _cached(key, grid, m):
            items.append(
                {
                    "kind": "floor_contour",
                    "id": m.id,
                    "mine_id": m.id,
                    "name": m.name,
                    "part": part,
                    "elevation_m": floor,
                    "polylines": polygon_overlay(v.site, v.model, lines) if lines else [],
                }
            )
    return items
