"""Excavated volumes per mine between two layers of a terrain stack, and the difference map.

A terrain stack is a base DEM and its survey patches (`Dem.base_dem_id` = the base,
`Dem.surveyed_at` = when flown). A layer *covers* a mine when its WGS84 bounds overlap the
mine's area: the licence's bounding box grown by the cross-border radius. Layers are ordered
by `surveyed_at` (a base without one is the oldest), then id. Defaults: `after` = the newest
patch covering the mine (any stack), `before` = the next older layer of the same stack
covering it (its base counts); with one of them given, the other is its neighbour in that
stack. Each DEM is compared where it has data (older layers are not composited under it).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Dem, Mine
from app.errors import InvalidError, NotFoundError
from app.geo.dem import DemGrid
from app.geo.errors import GeoError
from app.geo.polygons import from_geojson
from app.geo.volume_png import difference_png
from app.geo.volumes import DEFAULT_MAX_CELLS, VolumeResult, compute_volumes
from app.services import dem_cache
from app.services.mines import get_mine

_OLDEST = datetime(1, 1, 1, tzinfo=UTC)
_M_PER_DEG = 111_320.0
_lock = threading.Lock()
_results: OrderedDict[tuple[Any, ...], tuple[VolumeResult, list[float | None]]] = OrderedDict()
_pngs: OrderedDict[tuple[Any, ...], tuple[bytes, list[float], float]] = OrderedDict()
_KEEP = 4


@dataclass(frozen=True)
class MineVolumes:
    """The volumes of a mine between two layers, and what they were computed from."""

    mine: Mine
    before: Dem
    after: Dem
    result: VolumeResult
    part_floors_m: list[float | None]


def mine_area_bbox(mine: Mine) -> tuple[float, float, float, float]:
    """The licence's WGS84 bounding box grown by the cross-border radius (degrees)."""
    w, s, e, n = from_geojson(mine.licensed_area).bounds
    pad_lat = mine.cross_border_radius_m / _M_PER_DEG
    pad_lon = pad_lat / max(math.cos(math.radians(max(abs(s), abs(n)))), 1e-6)
    return w - pad_lon, s - pad_lat, e + pad_lon, n + pad_lat


def covers(dem: Dem, box: tuple[float, float, float, float]) -> bool:
    """True when the DEM's WGS84 bounds overlap the box."""
    w, s, e, n = dem.bounds_wgs84
    return w < box[2] and e > box[0] and s < box[3] and n > box[1]


def _when(dem: Dem) -> tuple[datetime, int]:
    """A layer's place in time: surveyed_at (a base without one first), then id."""
    at = dem.surveyed_at
    if at is not None and at.tzinfo is None:
        at = at.replace(tzinfo=UTC)
    return (at or _OLDEST, dem.id)


def _stack_id(dem: Dem) -> int:
    """The id of the base DEM of the stack a DEM belongs to."""
    return dem.base_dem_id or dem.id


def _stack(session: Session, base_id: int, box: tuple[float, float, float, float]) -> list[Dem]:
    """The layers of a stack that cover the box, oldest first."""
    rows = session.scalars(
        select(Dem).where((Dem.id == base_id) | (Dem.base_dem_id == base_id))
    ).all()
    return sorted((d for d in rows if covers(d, box)), key=_when)


def _dem(session: Session, dem_id: int, field: str) -> Dem:
    """A DEM row, or 404 naming the query field."""
    dem = session.get(Dem, dem_id)
    if dem is None:
        raise NotFoundError(f"no DEM {dem_id} ({field})")
    return dem


def resolve_pair(
    session: Session, mine: Mine, before_id: int | None, after_id: int | None
) -> tuple[Dem, Dem]:
    """The (before, after) layers, explicit or by default (see the module docstring)."""
    box = mine_area_bbox(mine)
    given = {f: _dem(session, i, f) for f, i in (("before", before_id), ("after", after_id)) if i}
    for field, dem in given.items():
        if not covers(dem, box):
            raise InvalidError(
                f"DEM {dem.id} does not cover mine {mine.id} (its licence and "
                f"{mine.cross_border_radius_m:g} m around)",
                ["query", field],
            )
    if not given:
        patches = session.scalars(select(Dem).where(Dem.base_dem_id.is_not(None))).all()
        mine_patches = sorted((d for d in patches if covers(d, box)), key=_when)
        if not mine_patches:
            raise NotFoundError(
                f"no survey patch covers mine {mine.id}; upload one, or give before and after"
            )
        given["after"] = mine_patches[-1]
    anchor = given.get("after") or given["before"]
    layers = _stack(session, _stack_id(anchor), box)
    if "before" not in given:
        older = [d for d in layers if _when(d) < _when(given["after"])]
        if not older:
            raise InvalidError(
                f"no older layer of DEM {given['after'].id}'s terrain stack covers mine "
                f"{mine.id}; give before",
                ["query", "before"],
            )
        given["before"] = older[-1]
    if "after" not in given:
        newer = [d for d in layers if _when(d) > _when(given["before"])]
        if not newer:
            raise InvalidError(
                f"no newer layer of DEM {given['before'].id}'s terrain stack covers mine "
                f"{mine.id}; give after",
                ["query", "after"],
            )
        given["after"] = newer[-1]
    before, after = given["before"], given["after"]
    if _stack_id(before) != _stack_id(after):
        raise InvalidError(
            f"DEM {after.id} is not a layer of the terrain stack of DEM {before.id} "
            f"(bases {_stack_id(after)} and {_stack_id(before)})",
            ["query", "after"],
        )
    if before.id == after.id:
        raise InvalidError("before and after are the same DEM", ["query", "after"])
    if _when(before) >= _when(after):
        raise InvalidError(
            f"before (DEM {before.id}) is not older than after (DEM {after.id})",
            ["query", "before"],
        )
    return before, after


def part_floors(mine: Mine) -> list[float | None]:
    """Each licence part's floor: its own min_elevation_m, else the mine's, else None."""
    geom = from_geojson(mine.licensed_area)
    n = len(getattr(geom, "geoms", [geom]))
    parts = list(getattr(mine, "part_elevations", None) or [])
    default = getattr(mine, "min_elevation_m", None)
    out: list[float | None] = []
    for i in range(n):
        own = parts[i] if i < len(parts) and isinstance(parts[i], dict) else {}
        value = own.get("min_elevation_m")
        out.append(float(value) if value is not None else default)
    return out


def _surface(session: Session, mine: Mine, dem: Dem, field: str, max_cells: int) -> DemGrid:
    """The DEM's window over the mine's area (decimated from overviews past max_cells)."""
    w, s, e, n = mine_area_bbox(mine)
    lat, lon = (s + n) / 2, (w + e) / 2
    half = math.hypot((e - w) * math.cos(math.radians(lat)), n - s) * _M_PER_DEG / 2
    grid = dem_cache.get_window(session, dem.id, lat, lon, half + 50.0, max_cells)
    if grid.heights.size == 0:
        raise InvalidError(f"DEM {dem.id} does not cover mine {mine.id}", ["query", field])
    return grid


def _key(mine: Mine, before: Dem, after: Dem, noise_m: float, max_cells: int) -> tuple[Any, ...]:
    """The cache key: what the figures depend on."""
    return (mine.id, mine.updated_at, before.id, before.sha256, after.id, after.sha256,
            noise_m, max_cells)  # fmt: skip


def mine_volumes(
    session: Session,
    mine_id: int,
    before_id: int | None,
    after_id: int | None,
    noise_m: float = 0.5,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> MineVolumes:
    """Cut and fill inside and outside a mine's licence, and below its floor, cached."""
    mine = get_mine(session, mine_id)
    before, after = resolve_pair(session, mine, before_id, after_id)
    key = _key(mine, before, after, noise_m, max_cells)
    with _lock:
        hit = _results.get(key)
        if hit is not None:
            _results.move_to_end(key)
    if hit is None:
        floors = part_floors(mine)
        try:
            result = compute_volumes(
                _surface(session, mine, before, "before", max_cells),
                _surface(session, mine, after, "after", max_cells),
                from_geojson(mine.licensed_area),
                mine.cross_border_radius_m,
                floors,
                noise_m,
                max_cells,
            )
        except GeoError as exc:
            raise InvalidError(exc.message, ["query", exc.field or "after"]) from exc
        hit = (result, floors)
        with _lock:
            _results[key] = hit
            while len(_results) > _KEEP:
                _results.popitem(last=False)
    return MineVolumes(mine, before, after, hit[0], hit[1])


def volume_png(
    session: Session,
    mine_id: int,
    before_id: int | None,
    after_id: int | None,
    noise_m: float = 0.5,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> tuple[MineVolumes, bytes, list[float], float]:
    """The difference map PNG, its WGS84 bounds and colour scale (m), cached."""
    mv = mine_volumes(session, mine_id, before_id, after_id, noise_m, max_cells)
    key = _key(mv.mine, mv.before, mv.after, noise_m, max_cells)
    with _lock:
        hit = _pngs.get(key)
    if hit is None:
        hit = difference_png(mv.result, from_geojson(mv.mine.licensed_area))
        with _lock:
            _pngs[key] = hit
            while len(_pngs) > _KEEP:
                _pngs.popitem(last=False)
    return (mv, *hit)
