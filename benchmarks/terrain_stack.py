"""Composite terrain of a base DEM and a drone survey: time and memory (issue 19).

Run: python3 benchmarks/terrain_stack.py

The real Aletsch DEM (LV03, 25 m, 693 x 720) as the base window, and a synthetic drone
survey in CH1903+ / LV95 over 1 km x 1 km at 1 m (and 0.25 m) cells. Prints, per case:
the composite's cell size and count, the time to compose and to build the cast-ready
Terrain, and the bytes held (composite float32 heights + the Terrain's float64 heights
and max-height pyramid), i.e. what one camera window with patches costs a process.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from affine import Affine
from pyproj import Transformer

from app.geo.dem import prepare_dem
from app.geo.raycast import Terrain
from app.geo.terrain_stack import compose, plan
from tests.geotiff import float_tif

DEM = Path("/work/shared/data/dem/aletsch_aster_25m_epsg21781.tif")


def _survey(cell: float, half: float = 500.0) -> bytes:
    """A flat-with-a-pit drone DEM around (8.06 E, 46.43 N) in LV95."""
    x, y = Transformer.from_crs("EPSG:4326", "EPSG:2056", always_xy=True).transform(8.06, 46.43)
    n = int(2 * half / cell)
    c = (np.arange(n) + 0.5) * cell - half
    r2 = (c[None, :] ** 2 + c[:, None] ** 2) / 300.0**2
    h = (2100.0 - 40.0 * np.clip(1 - r2, 0, None)).astype(np.float32)
    return float_tif(h, Affine(cell, 0, x - half, 0, -cell, y + half), "EPSG:2056")


def main() -> None:
    """Print the figures."""
    base = prepare_dem(DEM.read_bytes(), 0.0).grid
    print(f"base: {base.shape[1]} x {base.shape[0]} cells of {abs(base.transform.a):.1f} m")
    for cell, cap in ((1.0, 16_000_000), (0.25, 16_000_000), (1.0, 4_000_000)):
        patch = prepare_dem(_survey(cell)).grid
        p = plan(base, [patch], cap)
        t0 = time.perf_counter()
        grid = compose(base, [patch], 3, cap)
        t1 = time.perf_counter()
        terr = Terrain.from_grid(grid)
        t2 = time.perf_counter()
        held = grid.heights.nbytes + terr.heights.nbytes + terr.pyr.nbytes
        print(
            f"patch {cell:g} m ({patch.shape[1]}x{patch.shape[0]}), cap {cap / 1e6:g} M: "
            f"composite {p.cell_m[0]:.2f} m, {p.cells / 1e6:.1f} M cells; compose "
            f"{t1 - t0:.2f} s, terrain {t2 - t1:.2f} s; held {held / 2**20:.0f} MiB"
        )


if __name__ == "__main__":
    main()
