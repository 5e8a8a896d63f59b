"""The camera's local east-north frame and its exact link to the DEM grid.

Horizontal offsets (e, n) from the camera are azimuthal-equidistant coordinates centred
on the camera: the point at (e, n) lies at geodesic distance √(e² + n²) and true azimuth
atan2(e, n) from it. They are ground offsets: a point of the straight ray at
tangent-plane distance D and height H stands over the ground offset D·(1 − H/R) (see
`ground_scale`). Azimuths are true-north by construction, and the meridian convergence of
the DEM's projection (over 1° at a UTM zone edge) is carried exactly by pyproj. The
frame is on the WGS84 datum (`+datum=WGS84`, never a bare `+ellps=`): from it to the
DEM's CRS goes through WGS84 lon/lat and the DEM's own stored datum transformation
(`DemGrid.link`), never through PROJ's choice of the day. For speed, (e, n) ->
fractional DEM (col, row) is tabulated on a node grid and interpolated bilinearly; the
table error is below a few millimetres at the node spacing used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import CRS, Transformer

from app.geo.crs import WGS84
from app.geo.datums import DatumLink
from app.geo.dem import DemGrid

EARTH_RADIUS_M = 6_371_000.0
# the default coefficient of atmospheric refraction (DESIGN.md §5)
REFRACTION_K = 0.13


def curvature_coefficient(k: float) -> float:
    """c in the terrain drop c·D² = D²(1 − k)/(2R) (DESIGN.md §5)."""
    return (1.0 - k) / (2.0 * EARTH_RADIUS_M)


def ground_scale(height: np.ndarray | float) -> np.ndarray:
    """Ground (ellipsoid surface) distance per tangent-plane metre at a height.

    A point at tangent-plane distance D from the camera and height H above the ellipsoid
    stands over the ground point at geodesic distance D·R/(R + H) ≈ D·(1 − H/R): 2.4 m
    less at 10 km for terrain at 1500 m. (e, n) offsets of the frame are ground offsets;
    the straight ray lives in the tangent plane. DEM heights stand in for ellipsoidal ones
    (a geoid undulation N shifts the ground point by N·D/R, 0.16 m at 10 km for N = 100 m).
    """
    return 1.0 - np.asarray(height, float) / EARTH_RADIUS_M


@dataclass(frozen=True)
class ToDem:
    """Local (e, n) -> DEM CRS (x, y): the WGS84 frame, then the DEM's datum link."""

    to_wgs84: Transformer
    link: DatumLink

    def transform(self, e: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """DEM CRS coordinates of local offsets."""
        lon, lat = self.to_wgs84.transform(np.asarray(e, float), np.asarray(n, float))
        return self.link.from_wgs84(lon, lat)

    def inverse(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local offsets of DEM CRS coordinates."""
        lon, lat = self.link.to_wgs84(x, y)
        return self.to_wgs84.transform(lon, lat, direction="INVERSE")


@dataclass(frozen=True)
class LocalFrame:
    """ENU frame at a camera, with the (e, n) -> DEM (col, row) table."""

    lat: float
    lon: float
    grid: DemGrid
    to_dem: ToDem
    to_wgs84: Transformer
    from_wgs84: Transformer
    e0: float
    n0: float
    spacing: float
    tab_col: np.ndarray  # (n_e, n_n)
    tab_row: np.ndarray

    @staticmethod
    def build(grid: DemGrid, lat: float, lon: float, max_range_m: float) -> LocalFrame:
        """Build the frame and its table over the DEM's extent within `max_range_m`."""
        aeqd = CRS.from_proj4(f"+proj=aeqd +lat_0={lat!r} +lon_0={lon!r} +datum=WGS84 +units=m")
        to_wgs84 = Transformer.from_crs(aeqd, WGS84, always_xy=True)
        to_dem = ToDem(to_wgs84, grid.link)
        rows, cols = grid.shape
        t = grid.transform
        # the DEM's outline (densified) in the local frame
        edge = np.linspace(0, 1, 64)
        cx = np.concatenate([edge * cols, np.full(64, cols), edge[::-1] * cols, np.zeros(64)])
        cy = np.concatenate([np.zeros(64), edge * rows, np.full(64, rows), edge[::-1] * rows])
        xs, ys = t.c + t.a * cx, t.f + t.e * cy
        ee, nn = to_dem.inverse(xs, ys)
        lim = max_range_m * 1.02 + 500.0
        e_lo, e_hi = max(np.nanmin(ee), -lim), min(np.nanmax(ee), lim)
        n_lo, n_hi = max(np.nanmin(nn), -lim), min(np.nanmax(nn), lim)
        extent = max(e_hi - e_lo, n_hi - n_lo, 1.0)
        spacing = float(min(250.0, max(extent / 511.0, extent / 8.0)))
        ne = int(np.ceil((e_hi - e_lo) / spacing)) + 2
        nn_ = int(np.ceil((n_hi - n_lo) / spacing)) + 2
        ge = e_lo - spacing / 2 + spacing * np.arange(ne)
        gn = n_lo - spacing / 2 + spacing * np.arange(nn_)
        me, mn = np.meshgrid(ge, gn, indexing="ij")
        x, y = to_dem.transform(me.ravel(), mn.ravel())
        col, row = grid.to_colrow(np.asarray(x), np.asarray(y))
        return LocalFrame(
            lat,
            lon,
            grid,
            to_dem,
            to_wgs84,
            Transformer.from_crs(WGS84, aeqd, always_xy=True),
            float(ge[0]),
            float(gn[0]),
            spacing,
            np.ascontiguousarray(col.reshape(ne, nn_)),
            np.ascontiguousarray(row.reshape(ne, nn_)),
        )

    def enu_to_lonlat(self, e: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 lon/lat of local horizontal offsets."""
        lon, lat = self.to_wgs84.transform(np.asarray(e, float), np.asarray(n, float))
        return np.asarray(lon), np.asarray(lat)

    def lonlat_to_enu(self, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local horizontal offsets of WGS84 points."""
        e, n = self.from_wgs84.transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(e), np.asarray(n)

    def enu_to_colrow(self, e: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact fractional DEM (col, row) of local offsets (pyproj, not the table)."""
        x, y = self.to_dem.transform(np.asarray(e, float), np.asarray(n, float))
        return self.grid.to_colrow(np.asarray(x), np.asarray(y))

    def ground_height(self, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Bilinear DEM height under local offsets (NaN off the DEM or on no-data)."""
        x, y = self.to_dem.transform(np.asarray(e, float), np.asarray(n, float))
        return self.grid.sample(np.asarray(x), np.asarray(y))
