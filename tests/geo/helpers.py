"""Synthetic terrains and cameras for geometry tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from affine import Affine
from pyproj import CRS

from app.geo.crs import WGS84, transformer, utm_crs_for
from app.geo.dem import DemGrid
from app.geo.georef import Site
from app.geo.local import LocalFrame
from app.geo.raycast import Terrain


def synthetic_grid(
    lon: float,
    lat: float,
    size_m: float,
    cell: float,
    fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    crs: CRS | None = None,
) -> DemGrid:
    """A north-up grid centred on (lon, lat) with heights fn(x, y) of grid metres."""
    crs = crs or utm_crs_for(lon, lat)
    x0, y0 = transformer(WGS84, crs).transform(lon, lat)
    n = int(size_m / cell)
    left, top = x0 - n * cell / 2, y0 + n * cell / 2
    t = Affine(cell, 0, left, 0, -cell, top)
    cols = left + cell * (np.arange(n) + 0.5)
    rows = top - cell * (np.arange(n) + 0.5)
    xx, yy = np.meshgrid(cols, rows)
    return DemGrid(fn(xx, yy).astype(np.float32), t, crs)


def site_for(
    grid: DemGrid,
    lon: float,
    lat: float,
    height: float,
    k: float = 0.13,
    max_range: float = 20_000.0,
) -> Site:
    """A Site for a camera at (lon, lat, height)."""
    return Site(
        Terrain.from_grid(grid),
        LocalFrame.build(grid, lat, lon, max_range),
        height,
        k,
        max_range_m=max_range,
    )
