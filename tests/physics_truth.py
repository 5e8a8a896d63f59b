"""An independent camera: ground heights read from the GeoTIFF with rasterio, positions
through pyproj ECEF (EPSG:4979 -> EPSG:4978) and an ENU rotation written here, pixels by
cv2.projectPoints with a pan/tilt rotation built here. Shares no code with app/geo: the
reference the physics tests (tests/test_physics.py) hold the server's sizes and speeds to."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import rasterio
from pyproj import Geod, Transformer

from tests.conftest import DEMS

EARTH_R = 6_371_000.0
GEOD = Geod(ellps="WGS84")
_TO_ECEF = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


@dataclass(frozen=True)
class Raster:
    """A DEM's heights and its pixel-is-area affine transform."""

    heights: np.ndarray
    inv: object  # the inverse affine: (x, y) -> (col, row) of the cell corner grid
    to_crs: Transformer

    def height(self, lon: float, lat: float) -> float:
        """Bilinear height between cell centres at a WGS84 point."""
        x, y = self.to_crs.transform(lon, lat)
        col, row = self.inv * (x, y)  # type: ignore[operator]
        c, r = col - 0.5, row - 0.5  # cell centres
        i, j = int(math.floor(c)), int(math.floor(r))
        p, q = c - i, r - j
        h = self.heights
        top = (1 - p) * h[j, i] + p * h[j, i + 1]
        bot = (1 - p) * h[j + 1, i] + p * h[j + 1, i + 1]
        return float((1 - q) * top + q * bot)


@cache
def raster(name: str = "aletsch_aster_25m_epsg21781.tif") -> Raster:
    """One of the shared DEMs, read with rasterio."""
    with rasterio.open(Path(DEMS) / name) as ds:
        return Raster(
            ds.read(1).astype(float),
            ~ds.transform,
            Transformer.from_crs("EPSG:4326", ds.crs, always_xy=True),
        )


def ecef(lon: float, lat: float, h: float) -> np.ndarray:
    """Earth-centred coordinates of a WGS84 point (DEM height taken as ellipsoidal)."""
    return np.array(_TO_ECEF.transform(lon, lat, h))


def enu_basis(lon: float, lat: float) -> np.ndarray:
    """Rows: the east, north and up unit vectors at a point, in ECEF."""
    lo, la = math.radians(lon), math.radians(lat)
    east = [-math.sin(lo), math.cos(lo), 0.0]
    north = [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)]
    up = [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)]
    return np.array([east, north, up])


def look_rotation(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """ENU -> camera (x right, y down, z forward) for a camera turned `pan_deg` clockwise
    from north and `tilt_deg` up: a level camera facing north, panned about the vertical,
    then tilted about its own x axis (elementary rotations through cv2.Rodrigues)."""
    level_north = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # E->x, U->-y, N->z
    # turn the world back by the pan (counter-clockwise about up: azimuth pan -> north)
    pan = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(pan_deg)]))[0]
    # then down by the tilt about the camera's x (elevation tilt -> straight ahead)
    tilt = cv2.Rodrigues(np.array([-math.radians(tilt_deg), 0.0, 0.0]))[0]
    return tilt @ level_north @ pan


@dataclass(frozen=True)
class TruthCamera:
    """A pinhole at a WGS84 point with fx = zoom·fx1, seen through a refracting air."""

    lon: float
    lat: float
    h: float
    fx1: float = 1800.0
    cx: float = 959.5
    cy: float = 539.5
    refraction_k: float = 0.13

    def enu(self, lon: float, lat: float, h: float) -> np.ndarray:
        """A point's geometric east/north/up from the camera centre, metres."""
        return enu_basis(self.lon, self.lat) @ (
            ecef(lon, lat, h) - ecef(self.lon, self.lat, self.h)
        )

    def apparent(self, p: np.ndarray) -> np.ndarray:
        """Where refraction shows ENU points: lifted by k·d²/(2R) (d horizontal range)."""
        p = np.atleast_2d(np.asarray(p, float)).copy()
        d2 = p[:, 0] ** 2 + p[:, 1] ** 2
        p[:, 2] += self.refraction_k * d2 / (2 * EARTH_R)
        return p

    def pixels(self, p: np.ndarray, pan: float, tilt: float, zoom: float) -> np.ndarray:
        """(n, 2) pixels of ENU points (refraction applied) at a PTZ."""
        r = look_rotation(pan, tilt)
        f = self.fx1 * zoom
        k = np.array([[f, 0, self.cx], [0, f, self.cy], [0, 0, 1.0]])
        rvec = cv2.Rodrigues(r)[0]
        uv, _ = cv2.projectPoints(self.apparent(p), rvec, np.zeros(3), k, np.zeros(5))
        return uv.reshape(-1, 2)

    def aim(self, p: np.ndarray) -> tuple[float, float]:
        """Pan and tilt (degrees) that put an ENU point at the principal point."""
        a = self.apparent(p)[0]
        return (
            math.degrees(math.atan2(a[0], a[1])) % 360,
            math.degrees(math.atan2(a[2], math.hypot(a[0], a[1]))),
        )


@dataclass(frozen=True)
class Machine:
    """An upright W x H m face standing on the ground at a point."""

    lon: float
    lat: float
    width_m: float
    height_m: float

    def ground(self) -> float:
        """Its ground height, from the GeoTIFF."""
        return raster().height(self.lon, self.lat)

    def corners(self, cam: TruthCamera) -> np.ndarray:
        """Its four corners in the camera's ENU, the face square to the line of sight."""
        base = cam.enu(self.lon, self.lat, self.ground())
        top = cam.enu(self.lon, self.lat, self.ground() + self.height_m) - base  # local up
        across = np.array([-base[1], base[0], 0.0])
        across *= self.width_m / 2 / np.linalg.norm(across)
        return np.array([base - across, base + across, base - across + top, base + across + top])

    def bbox(self, cam: TruthCamera, pan: float, tilt: float, zoom: float) -> list[float]:
        """The image box of its face at a PTZ: x1, y1, x2, y2."""
        uv = cam.pixels(self.corners(cam), pan, tilt, zoom)
        return [
            float(uv[:, 0].min()),
            float(uv[:, 1].min()),
            float(uv[:, 0].max()),
            float(uv[:, 1].max()),
        ]


def walk(lon: float, lat: float, azimuth_deg: float, metres: float) -> tuple[float, float]:
    """The point `metres` along the geodesic from a point at an azimuth."""
    lo, la, _ = GEOD.fwd(lon, lat, azimuth_deg, metres)
    return float(lo), float(la)


def ground_distance(cam: TruthCamera, lon: float, lat: float) -> float:
    """Geodesic distance from the camera to a point, metres."""
    return float(GEOD.inv(cam.lon, cam.lat, lon, lat)[2])
