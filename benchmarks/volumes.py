"""Excavated volumes between a base DEM and a drone survey: time, memory, error (issue 19).

Run: python3 benchmarks/volumes.py

A 5 m UTM 50N base (4 km x 4 km) and a 0.5 m survey in CGCS2000 / 3-degree GK CM 114E
(EPSG:4547) over 1.6 km x 1.6 km, a 200 m x 300 m x 10 m pit (600 000 m³) dug across the
east edge of a 600 m x 600 m licence with a 300 m cross-border radius. Prints, per cell cap:
the common grid, the time to compute the volumes and to render the PNG, the peak memory
the computation allocates (tracemalloc, numpy included) and the error against the truth.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
from pyproj import CRS, Proj, Transformer
from rasterio.io import MemoryFile
from rasterio.transform import from_origin
from shapely.geometry import Polygon

from app.geo.dem import prepare_dem
from app.geo.volume_png import difference_png
from app.geo.volumes import compute_volumes

UTM = CRS.from_epsg(32650)
X0, Y0 = 228_000.0, 2_857_000.0
PIT = (X0 + 1900.0, X0 + 2100.0, Y0 - 2150.0, Y0 - 1850.0)
EAST = X0 + 2000.0


def surface(x: np.ndarray, y: np.ndarray, dug: bool) -> np.ndarray:
    """Rolling ground, with the pit when dug."""
    h = 300.0 + 20.0 * np.sin((x - X0) / 400.0) * np.cos((y - Y0) / 500.0)
    if dug:
        h = h - np.where((x > PIT[0]) & (x < PIT[1]) & (y > PIT[2]) & (y < PIT[3]), 10.0, 0.0)
    return h


def tiff(h: np.ndarray, left: float, top: float, res: float, crs: CRS) -> bytes:
    """A float32 GeoTIFF."""
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff", width=h.shape[1], height=h.shape[0], count=1, dtype="float32",
            crs=crs.to_wkt(), transform=from_origin(left, top, res, res),
        ) as dst:  # fmt: skip
            dst.write(h.astype(np.float32), 1)
        return mem.read()


def main() -> None:
    """Build the scene, run each cap, print the figures."""
    c = (np.arange(800) + 0.5) * 5.0
    gx, gy = np.meshgrid(X0 + c, Y0 - c)
    base = prepare_dem(tiff(surface(gx, gy, False), X0, Y0, 5.0, UTM)).grid
    gk = CRS.from_epsg(4547)
    ex, ey = Transformer.from_crs(UTM, gk, always_xy=True).transform(X0 + 2000, Y0 - 2000)
    left, top, res, n = np.floor(ex - 800), np.ceil(ey + 800), 0.5, 3200
    s = (np.arange(n) + 0.5) * res
    sx, sy = np.meshgrid(left + s, top - s)
    ux, uy = Transformer.from_crs(gk, UTM, always_xy=True).transform(sx, sy)
    survey = prepare_dem(tiff(surface(ux, uy, True), left, top, res, gk)).grid
    del sx, sy, ux, uy
    lic = Polygon(
        [(X0 + 1400, Y0 - 2300), (EAST, Y0 - 2300), (EAST, Y0 - 1700), (X0 + 1400, Y0 - 1700)]
    )
    to_wgs = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
    licence = Polygon([to_wgs.transform(x, y) for x, y in lic.exterior.coords])
    lon, lat = to_wgs.transform(EAST, Y0 - 2000)
    half = 100 * 300 * 10 / Proj(UTM).get_factors(lon, lat).areal_scale
    print(
        f"survey {survey.shape[1]} x {survey.shape[0]} cells at 0.5 m; "
        f"truth {half:,.0f} m³ each side"
    )
    for cap in (4_000_000, 16_000_000):
        tracemalloc.start()
        t0 = time.perf_counter()
        r = compute_volumes(base, survey, licence, 300.0, [None], 0.5, cap)
        t1 = time.perf_counter()
        png, _, _ = difference_png(r, licence)
        t2 = time.perf_counter()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        err_in = (r.inside.cut_m3 - half) / half * 100
        err_out = (r.outside.cut_m3 - half) / half * 100
        print(
            f"cap {cap:>10,}: grid {r.grid.shape[1]} x {r.grid.shape[0]} at "
            f"{r.grid.resolution_m:.2f} m, volumes {t1 - t0:.2f} s, PNG {t2 - t1:.2f} s "
            f"({len(png) / 1024:.0f} KiB), peak {peak / 2**20:.0f} MiB; cut inside "
            f"{r.inside.cut_m3:,.0f} ({err_in:+.2f} %), outside {r.outside.cut_m3:,.0f} "
            f"({err_out:+.2f} %), fill {r.inside.fill_m3 + r.outside.fill_m3:,.0f} m³"
        )


if __name__ == "__main__":
    main()
