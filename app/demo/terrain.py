"""Deterministic procedural terrain: rolling hills and a terraced open pit, as a GeoTIFF;
and the site as a newer survey shows it (`make_survey`): a bench dug below a licence's
floor and a cut across its boundary, each a flat floor with ramps up to the old ground."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import rasterio
from pyproj import Transformer
from rasterio.transform import from_origin

CRS = "EPSG:32650"  # UTM zone 50N: Ganzhou, Jiangxi
CENTRE_LONLAT = (114.935, 25.83)
CELL_M = 10.0
SIZE = 600  # cells a side: 6 km
PIT_RADIUS_M = 260.0
PIT_FLOOR_DEPTH_M = 60.0
BENCH_HEIGHT_M = 10.0
BENCH_WIDTH_M = 22.0
# hills as (east m, north m, height m, radius m) from the centre; the cameras stand on two
HILLS = (
    (-900.0, 700.0, 190.0, 450.0),
    (1000.0, 500.0, 170.0, 420.0),
    (-300.0, -1300.0, 140.0, 600.0),
    (1700.0, -1100.0, 120.0, 500.0),
    (-1900.0, -300.0, 110.0, 650.0),
    (300.0, 1800.0, 150.0, 700.0),
)
PIT_CENTRE_EN = (0.0, 0.0)


@dataclass(frozen=True)
class Terrain:
    """The heights (north-up rows) and where they are."""

    z: np.ndarray
    pit: np.ndarray  # True where the pit has been dug (bare rock)
    west: float
    north: float
    cell_m: float
    crs: str

    def en(self) -> tuple[np.ndarray, np.ndarray]:
        """Local east / north metres of every cell centre (from the terrain's centre)."""
        half = self.z.shape[1] * self.cell_m / 2
        coords = (np.arange(self.z.shape[1]) + 0.5) * self.cell_m - half
        e, n = np.meshgrid(coords, -coords)
        return e, n

    def geotiff(self, window: tuple[float, float, float, float] | None = None) -> bytes:
        """The heights as a float32 GeoTIFF; `window` (east0, north0, east1, north1 local
        metres, on cell edges): only that part, as a drone survey would cover it."""
        z, west, north = self.z, self.west, self.north
        if window is not None:
            e0, n0, e1, n1 = window
            half = self.z.shape[1] * self.cell_m / 2
            c0, c1 = round((e0 + half) / self.cell_m), round((e1 + half) / self.cell_m)
            r0, r1 = round((half - n1) / self.cell_m), round((half - n0) / self.cell_m)
            z, west, north = z[r0:r1, c0:c1], west + c0 * self.cell_m, north - r0 * self.cell_m
        buf = io.BytesIO()
        with rasterio.open(
            buf,
            "w",
            driver="GTiff",
            width=z.shape[1],
            height=z.shape[0],
            count=1,
            dtype="float32",
            crs=self.crs,
            transform=from_origin(west, north, self.cell_m, self.cell_m),
            nodata=-9999.0,
        ) as ds:
            ds.write(z.astype(np.float32), 1)
        return buf.getvalue()


def _noise(rng: np.random.Generator, n: int, scales: tuple[float, ...]) -> np.ndarray:
    """Smooth fractal noise: random fields blurred at several scales, summed."""
    import cv2

    out = np.zeros((n, n))
    for i, s in enumerate(scales):
        f = cv2.GaussianBlur(rng.normal(size=(n, n)), (0, 0), s, borderType=cv2.BORDER_REFLECT)
        out += f / f.std() * (0.5**i)
    return out


def natural_height(e: np.ndarray, n: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
    """Hills over a gently tilted plain (no pit), at local metres from the centre."""
    z = 150.0 + 0.004 * e - 0.003 * n
    for he, hn, h, r in HILLS:
        z = z + h * np.exp(-((e - he) ** 2 + (n - hn) ** 2) / (2 * r * r))
    return z if noise is None else z + noise


def make_terrain(seed: int = 7) -> Terrain:
    """The demo DEM: the same heights for the same seed."""
    rng = np.random.default_rng(seed)
    to_utm = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    cx, cy = to_utm.transform(*CENTRE_LONLAT)
    half = SIZE * CELL_M / 2
    coords = (np.arange(SIZE) + 0.5) * CELL_M - half
    e, n = np.meshgrid(coords, -coords)  # row 0 is the north edge
    noise = 6.0 * _noise(rng, SIZE, (24.0, 8.0, 3.0))
    rim = natural_height(e, n, noise)
    r = np.hypot(e - PIT_CENTRE_EN[0], (n - PIT_CENTRE_EN[1]) * 1.25)  # a little elongated
    inside = r < PIT_RADIUS_M
    floor = float(rim[inside].min()) - PIT_FLOOR_DEPTH_M
    floor_r = PIT_RADIUS_M - PIT_FLOOR_DEPTH_M / BENCH_HEIGHT_M * BENCH_WIDTH_M
    steps = np.clip(np.ceil((r - floor_r) / BENCH_WIDTH_M), 0, None) * BENCH_HEIGHT_M
    z = np.where(inside, np.minimum(floor + steps, rim), rim)
    return Terrain(z, inside & (z < rim - 0.5), cx - half, cy + half, CELL_M, CRS)


@dataclass(frozen=True)
class Dig:
    """An excavation since the base DEM: a flat floor at `floor_m` over a rectangle (local
    metres) with ramps up to the old ground, of slope (rise / run) `ramps` on its west, east,
    south and north sides, no higher than `top_m`."""

    name: str
    e0: float
    n0: float
    e1: float
    n1: float
    floor_m: float
    ramps: tuple[float, float, float, float]
    top_m: float

    def apply(self, z: np.ndarray, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Heights `z` at local places `e`, `n` with this excavated: the lower of the old
        ground and the floor with its ramps, where the ramps are below their top."""
        w, east, s, north = self.ramps
        surface = (
            self.floor_m
            + w * np.maximum(self.e0 - e, 0.0)
            + east * np.maximum(e - self.e1, 0.0)
            + s * np.maximum(self.n0 - n, 0.0)
            + north * np.maximum(n - self.n1, 0.0)
        )
        return np.where(surface <= self.top_m, np.minimum(z, surface), z)


# Beiling sand pit, as its newest survey shows it: a 120 x 60 m bench dug to +167 m (14-18
# m into the ground, 8 m under the licence floor) with long ramps on the towers' side (north
# and west) so both look into it, and a cut across the licence's eastern boundary
DIGS = (
    Dig("deep bench", 700.0, -500.0, 820.0, -440.0, 167.0, (0.12, 0.3, 0.5, 0.1), 200.0),
    Dig("east cut", 830.0, -320.0, 890.0, -260.0, 180.0, (0.5, 0.5, 0.5, 0.5), 220.0),
)
# what the newer (drone) survey covers, local metres on cell edges
SURVEY_WINDOW = (300.0, -720.0, 1120.0, -40.0)


def make_survey(base: Terrain, digs: tuple[Dig, ...] = DIGS) -> Terrain:
    """The terrain as the newest survey shows it: `base` with `digs` excavated."""
    e, n = base.en()
    z = base.z.copy()
    for d in digs:
        z = d.apply(z, e, n)
    return Terrain(
        z,
        base.pit | (z < base.z - 0.5),
        base.west,
        base.north,
        base.cell_m,
        base.crs,
    )
