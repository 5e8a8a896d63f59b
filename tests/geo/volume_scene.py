"""A synthetic survey scene: a plane and a 40 m x 60 m x 5 m box dug across a licence edge.

The truth is analytic: the box holds 12 000 m³ of projected volume, straddling the
licence's east edge, half in, half out. Ground volumes divide by the CRS's areal scale
taken from pyproj's own `get_factors`. Surveys in another CRS are built by evaluating the
same analytic surface at each of their cell centres transformed with pyproj directly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pyproj import CRS, Proj, Transformer
from rasterio.io import MemoryFile
from rasterio.transform import from_origin
from shapely.geometry import Polygon

from app.geo.dem import DemGrid, prepare_dem

UTM = CRS.from_epsg(32650)
X0, Y0 = 230_000.0, 2_855_000.0  # UTM 50N origin of the base DEM (about 114.3 E, 25.8 N)
BOX = (X0 + 500.0, X0 + 540.0, Y0 - 560.0, Y0 - 500.0)  # x0, x1, y0, y1: 40 m x 60 m
LIC_EAST = X0 + 520.0  # the licence's east edge cuts the box in half
LICENCE_UTM = Polygon(
    [(X0 + 300, Y0 - 700), (LIC_EAST, Y0 - 700), (LIC_EAST, Y0 - 400), (X0 + 300, Y0 - 400)]
)
DEPTH = 5.0


def terrain(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The 'before' surface: a plane rising 5 cm per metre to the north."""
    return 300.0 + 0.05 * (y - (Y0 - 530.0))


def dug(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The 'after' surface: the box dug DEPTH metres into the plane."""
    inbox = (x > BOX[0]) & (x < BOX[1]) & (y > BOX[2]) & (y < BOX[3])
    return terrain(x, y) - np.where(inbox, DEPTH, 0.0)


def tiff(h: np.ndarray, transform: object, crs: CRS) -> bytes:
    """A float32 GeoTIFF."""
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=h.shape[1],
            height=h.shape[0],
            count=1,
            dtype="float32",
            crs=crs.to_wkt(),
            transform=transform,
            nodata=-9999.0,
        ) as dst:
            dst.write(h.astype(np.float32), 1)
        return mem.read()


def utm_tiff(
    surface: Any, res: float, size_m: float = 1200.0, x0: float = X0, y0: float = Y0
) -> bytes:
    """A GeoTIFF on UTM 50N cells of `res` metres from the corner (x0, y0)."""
    n = int(size_m / res)
    c = (np.arange(n) + 0.5) * res
    gx, gy = np.meshgrid(x0 + c, y0 - c)
    return tiff(surface(gx, gy), from_origin(x0, y0, res, res), UTM)


def utm_dem(surface: Any, res: float, size_m: float = 1200.0) -> DemGrid:
    """A DEM on UTM 50N cells of `res` metres from the origin (X0, Y0)."""
    return prepare_dem(utm_tiff(surface, res, size_m)).grid


def foreign_dem(surface: Any, crs: CRS, res: float) -> DemGrid:
    """A DEM in another CRS covering the area, heights evaluated through pyproj."""
    return prepare_dem(foreign_tiff(surface, crs, res)).grid


def foreign_tiff(surface: Any, crs: CRS, res: float) -> bytes:
    """A GeoTIFF in another CRS covering the area, heights evaluated through pyproj."""
    to_utm = Transformer.from_crs(crs, UTM, always_xy=True)
    from_utm = Transformer.from_crs(UTM, crs, always_xy=True)
    ex, ey = from_utm.transform(
        [X0 + 200, X0 + 900, X0 + 200, X0 + 900], [Y0 - 900, Y0 - 900, Y0 - 200, Y0 - 200]
    )
    left, top = np.floor(min(ex)), np.ceil(max(ey))
    cols, rows = int((max(ex) - left) / res), int((top - min(ey)) / res)
    gx, gy = np.meshgrid(left + (np.arange(cols) + 0.5) * res, top - (np.arange(rows) + 0.5) * res)
    ux, uy = to_utm.transform(gx, gy)
    return tiff(surface(ux, uy), from_origin(left, top, res, res), crs)


def licence_wgs84() -> Polygon:
    """The licence rectangle's corners in WGS84."""
    t = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
    return Polygon([t.transform(x, y) for x, y in LICENCE_UTM.exterior.coords])


def areal_scale() -> float:
    """UTM's areal scale at the box, from pyproj."""
    lon, lat = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True).transform(LIC_EAST, Y0 - 530)
    return Proj(UTM).get_factors(lon, lat).areal_scale


def below_floor_truth(floor: float) -> float:
    """Volume dug below the floor in the inside half, by fine numerical integration."""
    x = np.linspace(BOX[0], LIC_EAST, 801)[:-1] + (LIC_EAST - BOX[0]) / 1600
    y = np.linspace(BOX[2], BOX[3], 2401)[:-1] + (BOX[3] - BOX[2]) / 4800
    gx, gy = np.meshgrid(x, y)
    before = terrain(gx, gy)
    removed = np.maximum(np.minimum(before, floor) - (before - DEPTH), 0.0)
    return float(removed.mean() * (LIC_EAST - BOX[0]) * (BOX[3] - BOX[2])) / areal_scale()
