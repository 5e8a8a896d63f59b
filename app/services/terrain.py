"""Terrain stacks: a base DEM and its survey patches, the layers in force at a time, and
the composite terrain of a camera's window, cached per process (issue 19)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from datetime import UTC, datetime, timedelta
from typing import Any, BinaryIO

import numpy as np
from affine import Affine
from pyproj import CRS
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.config import get_settings
from app.db import audit
from app.db.models import Dem
from app.errors import InvalidError
from app.geo.datums import DatumLink, link_for
from app.geo.dem import DemGrid, outline
from app.geo.georef import Site
from app.geo.raycast import Terrain
from app.geo.terrain_stack import (
    Plan,
    boxes_overlap,
    compose_with_sigma,
    extent,
    plan,
    valid_box_in,
)
from app.services import dem_cache
from app.services.dems import create_dem, get_dem

BLEND_CELLS = 3
_MAX_COMPOSITES = 4
_lock = threading.Lock()
# (base sha, ((patch id, sha, its window), ...), base window, blend, cap) -> grid, terrain
_composites: OrderedDict[tuple[Any, ...], tuple[DemGrid, Terrain, DemGrid]] = OrderedDict()


def patches_of(session: Session, base_id: int) -> list[Dem]:
    """A base DEM's survey patches, newest first."""
    return list(
        session.scalars(
            select(Dem)
            .where(Dem.base_dem_id == base_id)
            .order_by(Dem.surveyed_at.desc(), Dem.id.desc())
        )
    )


def patches_at(session: Session, base: Dem, at: datetime | None) -> list[Dem]:
    """The patches of a base surveyed strictly before `at` (all when None), oldest first.

    A DEM that is itself a patch has none (a patch of a patch is refused on upload)."""
    if base.base_dem_id is not None:
        return []
    q = select(Dem).where(Dem.base_dem_id == base.id)
    if at is not None:
        q = q.where(Dem.surveyed_at < at)  # a survey flown at the capture is not yet in force
    return list(session.scalars(q.order_by(Dem.surveyed_at, Dem.id)))


def layers_at(session: Session, dem_id: int, at: datetime | None) -> list[Dem]:
    """The base DEM and the patches in force at `at` (all when None), oldest first."""
    base = get_dem(session, dem_id)
    return [base, *patches_at(session, base, at)]


def window(session: Session, dem_id: int, lat: float, lon: float, radius_m: float) -> DemGrid:
    """The DEM's window within a camera's reach of a point (as `views.site_for` reads it)."""
    return dem_cache.get_window(session, dem_id, lat, lon, dem_cache.reach_m(radius_m))


def _patch_window(
    session: Session, dem_id: int, lat: float, lon: float, radius_m: float
) -> DemGrid | None:
    """A patch's part within reach of a point (None: none of it)."""
    g = window(session, dem_id, lat, lon, radius_m)
    return g if g.shape[0] >= 2 and g.shape[1] >= 2 else None


def _stack(
    session: Session, base: Dem, patches: list[Dem], lat: float, lon: float, radius_m: float
) -> tuple[DemGrid, list[DemGrid | None], Plan]:
    """The base window, each patch's part within it, and the composite's plan."""
    win = window(session, base.id, lat, lon, radius_m)
    parts = [_patch_window(session, p.id, lat, lon, radius_m) for p in patches]
    present = [g for g in parts if g is not None]
    pl = plan(win, present, get_settings().terrain_max_cells, BLEND_CELLS)
    it = iter(pl.used)
    used = tuple(next(it) if g is not None else False for g in parts)
    return win, parts, Plan(pl.transform, pl.shape, used, pl.cell_m, pl.resampled)


def composite(
    session: Session, base: Dem, patches: list[Dem], lat: float, lon: float, radius_m: float
) -> tuple[DemGrid, Terrain, DemGrid] | None:
    """The composite grid, its cast-ready terrain and its per-cell vertical 1-sigma (m, on
    the same grid, blended from each layer's height_sigma_m) of the base and patches
    (oldest first) around a point, cached per process; None when no patch reaches the
    window (or every one that does is hidden under newer ones)."""
    win, parts, pl = _stack(session, base, patches, lat, lon, radius_m)
    if not any(pl.used):
        return None
    layer_key = tuple(
        (
            p.id,
            p.sha256,
            p.height_sigma_m,
            (tuple(g.transform)[:6], g.shape) if g is not None else None,
        )
        for p, g in zip(patches, parts, strict=True)
    )
    cap = get_settings().terrain_max_cells
    win_key = (tuple(win.transform)[:6], win.shape, base.height_sigma_m)
    key = (base.sha256, layer_key, win_key, BLEND_CELLS, cap)
    with _lock:
        hit = _composites.get(key)
        if hit is not None:
            _composites.move_to_end(key)
            return hit
    used = [(p, g) for p, g, u in zip(patches, parts, pl.used, strict=True) if u and g]
    sigmas = [base.height_sigma_m, *(p.height_sigma_m for p, _ in used)]
    grid, sig = compose_with_sigma(win, [g for _, g in used], sigmas, BLEND_CELLS, cap)
    assert sig is not None  # a used patch composes
    sgrid = DemGrid(sig, grid.transform, grid.crs, grid.link)
    result = (grid, Terrain.from_grid(grid), sgrid)
    with _lock:
        _composites[key] = result
        while len(_composites) > _MAX_COMPOSITES:
            _composites.popitem(last=False)
    return result


def _bounds(link: DatumLink, t: Affine, shape: tuple[int, int]) -> list[float]:
    """[west, south, east, north] of a grid."""
    lon, lat = link.to_wgs84(*outline(t, shape, 32))
    return [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())]


def describe_stack(
    session: Session, base: Dem, patches: list[Dem], lat: float, lon: float, radius_m: float
) -> dict[str, Any]:
    """What the composite around a point would be: per patch whether it reaches the window,
    the composite's cell size and count, and the window's bounds."""
    win, _parts, pl = _stack(session, base, patches, lat, lon, radius_m)
    composed = any(pl.used)
    t = pl.transform if composed else win.transform
    shape = pl.shape if composed else win.shape
    cell = pl.cell_m if composed else (abs(win.transform.a), abs(win.transform.e))
    return {
        "in_window": list(pl.used),
        "resolution_m": [float(cell[0]), float(cell[1])],
        "width": int(shape[1]),
        "height": int(shape[0]),
        "cells": int(shape[0] * shape[1]),
        "resampled": bool(composed and pl.resampled),
        "bounds_wgs84": _bounds(win.link, t, shape),
    }


def _link_of(dem: Dem) -> DatumLink:
    """A stored DEM's datum link, from its row (no pixels read)."""
    crs = CRS.from_wkt(dem.crs_wkt)
    if dem.datum_transformation:
        return DatumLink.from_record(crs, dem.datum_transformation)
    xs, ys = outline(Affine(*dem.transform), (dem.height, dem.width))
    return link_for(crs, xs, ys, field="file")  # a row stored before links were recorded


def create_survey(
    session: Session,
    base_id: int,
    name: str,
    data: bytes | BinaryIO,
    filename: str | None,
    nodata: float | None,
    actor: str,
    surveyed_at: datetime,
    max_future_s: float,
    height_sigma_m: float = 5.0,
    datum: dict[str, object] | None = None,
    max_cells: int | None = None,
) -> Dem:
    """Store a survey patch of a base DEM, imported like any DEM (`create_dem`)."""
    base = get_dem(session, base_id)
    if base.base_dem_id is not None:
        raise InvalidError(
            f"DEM {base_id} is itself a survey patch of DEM {base.base_dem_id}; "
            f"upload the survey to the base DEM {base.base_dem_id}",
            ["path", "dem_id"],
        )
    if surveyed_at.tzinfo is None:
        raise InvalidError("surveyed_at needs a time zone offset", ["body", "surveyed_at"])
    if surveyed_at > datetime.now(UTC) + timedelta(seconds=max_future_s):
        raise InvalidError(
            f"surveyed_at is more than {max_future_s:g} s in the future", ["body", "surveyed_at"]
        )
    dem = create_dem(session, name, data, filename, nodata, actor, height_sigma_m, datum, max_cells)
    patch = dem_cache.get_overview(session, dem.id)  # bounded: never the whole of a big one
    box = valid_box_in(_link_of(base), patch)
    base_box = extent(Affine(*base.transform), (base.height, base.width))
    if box is None or not boxes_overlap(box, base_box):
        raise InvalidError(
            f"the survey's data does not overlap its base DEM {base_id} ({base.name}): "
            f"bounds {[round(v, 5) for v in dem.bounds_wgs84]} against "
            f"{[round(v, 5) for v in base.bounds_wgs84]} (WGS84)",
            ["body", "file"],
        )
    dem.base_dem_id = base.id
    dem.surveyed_at = surveyed_at.astimezone(UTC)
    session.flush()
    audit.record(
        session,
        actor,
        "dem.survey",
        "dem",
        dem.id,
        {"base_dem_id": base.id, "surveyed_at": dem.surveyed_at.isoformat()},
    )
    return dem


def sigma_at(site: Site, east: np.ndarray, north: np.ndarray, default: float) -> np.ndarray:
    """The terrain's vertical 1-sigma (m) under local offsets of a site: its composite's
    per-cell sigma, `default` (the DEM's height_sigma_m) without one or off it."""
    e, n = np.atleast_1d(np.asarray(east, float)), np.atleast_1d(np.asarray(north, float))
    out = np.full(e.shape, float(default))
    g = site.height_sigma
    ok = np.isfinite(e) & np.isfinite(n)
    if g is None or not ok.any():
        return out
    x, y = site.frame.to_dem.transform(e[ok], n[ok])
    got = g.sample(np.asarray(x), np.asarray(y))
    out[ok] = np.where(np.isfinite(got), got, default)
    return out


def forget() -> None:
    """Drop this process's composites."""
    with _lock:
        _composites.clear()
