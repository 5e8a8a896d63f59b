"""DEM storage: an upload normalised block by block into a Cloud-Optimized GeoTIFF (tiled,
compressed, internal overviews), and windows of it read back at the level a use needs.

No step holds the whole grid: the source is read in strips of rows (NaN no-data, float32),
resampled to metres by GDAL's warper through a WarpedVRT, and the COG driver builds the
overviews from the staged file. Statistics (min, max, no-data fraction) are gathered per
strip. Files live in a private temporary directory that nothing else can name.
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from affine import Affine
from pyproj import CRS
from rasterio.enums import Resampling
from rasterio.io import DatasetReader
from rasterio.vrt import WarpedVRT
from rasterio.windows import Window

from app.geo.rasters import GDAL_CACHE_MB, SAFE_GDAL, open_geotiff

BLOCK = 512
STRIP_ROWS = 512
STRIP_CELLS = 8_388_608  # a strip of a very wide grid is fewer rows
# the stored blob: COG layout, 512 x 512 tiles, DEFLATE with the floating-point predictor,
# overviews averaged (no-data cells left out) down to one tile
COG_OPTIONS = {
    "BLOCKSIZE": str(BLOCK),
    "COMPRESS": "DEFLATE",
    "PREDICTOR": "YES",  # floating-point predictor (3) for float32
    "OVERVIEW_RESAMPLING": "AVERAGE",
    "BIGTIFF": "IF_SAFER",
}


@dataclass
class Stats:
    """Running height statistics over strips."""

    lo: float = math.inf
    hi: float = -math.inf
    finite: int = 0
    total: int = 0

    def add(self, band: np.ndarray) -> None:
        """Fold one strip in."""
        ok = np.isfinite(band)
        n = int(ok.sum())
        self.total += band.size
        if n:
            self.finite += n
            self.lo = min(self.lo, float(band[ok].min()))
            self.hi = max(self.hi, float(band[ok].max()))


@dataclass
class Stored:
    """The stored blob and what was learnt while writing it."""

    blob: bytes
    transform: Affine
    shape: tuple[int, int]
    stats: Stats = field(default_factory=Stats)


def _strips(rows: int, cols: int) -> list[Window]:
    """Windows of whole rows, STRIP_ROWS at most and about STRIP_CELLS cells each."""
    n = max(1, min(STRIP_ROWS, STRIP_CELLS // max(cols, 1)))
    return [Window(0, r, cols, min(n, rows - r)) for r in range(0, rows, n)]


def staging_profile(crs: CRS, t: Affine, rows: int, cols: int) -> dict[str, object]:
    """An uncompressed tiled float32 staging GeoTIFF."""
    return {
        "driver": "GTiff",
        "width": cols,
        "height": rows,
        "count": 1,
        "dtype": "float32",
        "crs": crs.to_wkt(),
        "transform": t,
        "nodata": float("nan"),
        "tiled": True,
        "blockxsize": BLOCK,
        "blockysize": BLOCK,
        "BIGTIFF": "IF_SAFER",
    }


def normalise(src: DatasetReader, nodata: float | None, path: Path, crs: CRS) -> Stats:
    """Copy band 1 to a float32 staging file, no-data (and non-finite) cells as NaN.

    The no-data value is compared in the source's own type widened to float64, as before."""
    stats = Stats()
    prof = staging_profile(crs, src.transform, src.height, src.width)
    with rasterio.open(path, "w", **prof) as dst:
        for win in _strips(src.height, src.width):
            raw = src.read(1, window=win, masked=False)
            mask = ~np.isfinite(raw)
            if nodata is not None and np.isfinite(nodata):
                mask |= raw == np.float64(nodata)
            band = raw.astype(np.float32)
            del raw
            band[mask] = np.nan
            stats.add(band)
            dst.write(band, 1, window=win)
    return stats


def warp(staged: Path, path: Path, dst_crs: CRS, dst_t: Affine, rows: int, cols: int) -> Stats:
    """Resample a staged grid to `dst_crs` (bilinear, NaN no-data) strip by strip."""
    stats = Stats()
    with (
        rasterio.open(staged) as src,
        WarpedVRT(
            src,
            crs=dst_crs.to_wkt(),
            transform=dst_t,
            width=cols,
            height=rows,
            resampling=Resampling.bilinear,
            src_nodata=np.nan,
            nodata=np.nan,
            dtype="float32",
        ) as vrt,
        rasterio.open(path, "w", **staging_profile(dst_crs, dst_t, rows, cols)) as dst,
    ):
        for win in _strips(rows, cols):
            band = vrt.read(1, window=win).astype(np.float32, copy=False)
            stats.add(band)
            dst.write(band, 1, window=win)
    return stats


def to_cog(staged: Path, path: Path) -> bytes:
    """Write the COG (overviews built by the driver from the staged file) and return it."""
    rasterio.shutil.copy(staged, path, driver="COG", **COG_OPTIONS)
    return path.read_bytes()


def record_suffix(record: object) -> bytes:
    """What `content_sha256` hashes after the blob: a newline and the record as JSON."""
    return b"\n" + json.dumps(record, sort_keys=True).encode()


def content_sha256(blob: bytes, record: object) -> str:
    """The hash of what is stored for a DEM: its blob, then its datum record as JSON."""
    h = hashlib.sha256(blob)
    h.update(record_suffix(record))
    return h.hexdigest()


def workdir() -> tempfile.TemporaryDirectory[str]:
    """A private directory for staging files (removed on exit)."""
    return tempfile.TemporaryDirectory(prefix="pitwatch-dem-")


def gdal_env() -> rasterio.Env:
    """GDAL settings for writing: the safe set and a bounded block cache."""
    return rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB, **SAFE_GDAL)


@dataclass(frozen=True)
class WindowSpec:
    """A window of a stored DEM: overview `level` (-1 = full resolution), its cells there,
    and the further integer `decimate` applied when even the coarsest level is too big."""

    level: int
    col: int
    row: int
    cols: int
    rows: int
    decimate: int = 1


def plan_window(
    src: DatasetReader, x: float, y: float, radius: float, max_cells: int
) -> WindowSpec:
    """The square window around CRS point (x, y) covering `radius` (CRS units) and a cell
    more, clipped to the grid (0 x 0 when the square misses it), on the finest level whose
    window has at most `max_cells` cells."""
    t, width, height = src.transform, src.width, src.height
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(radius)):
        return WindowSpec(-1, 0, 0, 0, 0)  # a point the DEM's CRS cannot hold: no cells
    factors = [1, *src.overviews(1)]
    spec = None
    for level, f in enumerate(factors):
        lw, lh = math.ceil(width / f), math.ceil(height / f)
        sx, sy = width / lw, height / lh  # the level's actual cell size, in native cells
        inv = ~(t * Affine.scale(sx, sy))
        col, row = inv * (x, y)
        rc, rr = radius / abs(t.a * sx), radius / abs(t.e * sy)
        c0, c1 = max(math.floor(col - rc) - 1, 0), min(math.ceil(col + rc) + 1, lw)
        r0, r1 = max(math.floor(row - rr) - 1, 0), min(math.ceil(row + rr) + 1, lh)
        if c1 <= c0 or r1 <= r0:
            return WindowSpec(-1, 0, 0, 0, 0)
        spec = WindowSpec(level - 1, c0, r0, c1 - c0, r1 - r0)
        if spec.cols * spec.rows <= max_cells:
            return spec
    assert spec is not None
    k = math.ceil(math.sqrt(spec.cols * spec.rows / max_cells))
    return WindowSpec(spec.level, spec.col, spec.row, spec.cols, spec.rows, k)


def read_window(blob: bytes | Path, spec: WindowSpec) -> tuple[np.ndarray, Affine]:
    """The heights (float32, NaN no-data) and transform of a planned window."""
    level = None if spec.level < 0 else spec.level
    if spec.cols == 0 or spec.rows == 0:
        return np.zeros((0, 0), np.float32), Affine.identity()
    with open_geotiff(blob, "data", overview_level=level) as src:
        win = Window(spec.col, spec.row, spec.cols, spec.rows)
        t = src.window_transform(win)
        if spec.decimate == 1:
            h = src.read(1, window=win, masked=False)
        else:
            shape = (math.ceil(spec.rows / spec.decimate), math.ceil(spec.cols / spec.decimate))
            h = src.read(
                1, window=win, out_shape=shape, resampling=Resampling.average, masked=False
            )
            t = t * Affine.scale(spec.cols / shape[1], spec.rows / shape[0])
        nd = src.nodata
    h = np.asarray(h, dtype=np.float32)
    if nd is not None and np.isfinite(nd):
        h[h == np.float32(nd)] = np.nan
    return h, t
