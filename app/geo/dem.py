"""Elevation models: GeoTIFF ingest into a metric float32 grid, and bilinear sampling."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from affine import Affine
from pyproj import CRS
from pyproj.crs import ProjectedCRS
from pyproj.crs.coordinate_operation import UTMConversion
from rasterio.enums import ColorInterp, Resampling
from rasterio.errors import RasterioError
from rasterio.io import MemoryFile
from rasterio.warp import calculate_default_transform, reproject

from app.geo.crs import is_metric_projected, utm_crs_for
from app.geo.datums import DEFAULT_MAX_ERROR_M, DatumLink, SiteTransformation, link_for
from app.geo.errors import GeoError
from app.geo.rasters import open_geotiff


def outline(transform: Affine, shape: tuple[int, int], n: int = 16) -> tuple[Any, Any]:
    """CRS coordinates of a grid's edge, densified (n points a side)."""
    rows, cols = shape
    edge = np.linspace(0.0, 1.0, n)
    cx = np.concatenate([edge * cols, np.full(n, cols), edge[::-1] * cols, np.zeros(n)])
    cy = np.concatenate([np.zeros(n), edge * rows, np.full(n, rows), edge[::-1] * rows])
    return transform.c + transform.a * cx, transform.f + transform.e * cy


@dataclass(frozen=True)
class DemGrid:
    """Heights (float32, NaN = no data) on a north-up metric grid, and its tie to WGS84.

    `link` is the datum transformation between the grid's CRS and WGS84; left out, it is
    chosen by the datum policy (`app.geo.datums.link_for`), which refuses a ballpark.
    """

    heights: np.ndarray
    transform: Affine
    crs: CRS
    link: DatumLink = field(default=None, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        """Choose the datum link when none was given."""
        if self.link is None:
            xs, ys = outline(self.transform, self.shape)
            object.__setattr__(self, "link", link_for(self.crs, xs, ys, field="file"))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.heights.shape  # type: ignore[return-value]

    def to_colrow(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (col, row) of cell centres for CRS coordinates."""
        inv = ~self.transform
        col = inv.a * x + inv.b * y + inv.c - 0.5
        row = inv.d * x + inv.e * y + inv.f - 0.5
        return col, row

    def sample(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Bilinear height at CRS points; NaN outside the grid or next to no-data."""
        xa, ya = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
        col, row = self.to_colrow(xa, ya)
        rows, cols = self.shape
        out = np.full(xa.shape, np.nan)
        ok = (col >= 0) & (row >= 0) & (col <= cols - 1) & (row <= rows - 1)
        if not ok.any():
            return out
        c, r = col[ok], row[ok]
        c0 = np.minimum(np.floor(c).astype(np.int64), max(cols - 2, 0))
        r0 = np.minimum(np.floor(r).astype(np.int64), max(rows - 2, 0))
        fc, fr = c - c0, r - r0
        c1, r1 = np.minimum(c0 + 1, cols - 1), np.minimum(r0 + 1, rows - 1)
        h = self.heights
        out[ok] = (
            h[r0, c0] * (1 - fc) * (1 - fr)
            + h[r0, c1] * fc * (1 - fr)
            + h[r1, c0] * (1 - fc) * fr
            + h[r1, c1] * fc * fr
        )
        return out

    def contains(self, x: float, y: float) -> bool:
        """True when a CRS point lies within the grid's cell-centre extent."""
        col, row = self.to_colrow(np.array([x]), np.array([y]))
        rows, cols = self.shape
        return bool(0 <= col[0] <= cols - 1 and 0 <= row[0] <= rows - 1)

    def bounds_wgs84(self) -> list[float]:
        """[west, south, east, north] in degrees."""
        lon, lat = self.link.to_wgs84(*outline(self.transform, self.shape, 32))
        return [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())]


@dataclass(frozen=True)
class PreparedDem:
    """A DEM ready to store: the grid, its GeoTIFF blob and what describes it."""

    grid: DemGrid
    blob: bytes
    sha256: str
    source_crs: str
    resampled: bool


def _read_single_band(
    data: bytes, nodata_override: float | None, max_cells: int | None
) -> tuple[np.ndarray, Affine, CRS]:
    """Open an uploaded GeoTIFF (safely, size checked first), check it is one band of heights."""
    try:
        with open_geotiff(data, "file", max_cells) as src:
            if src.count != 1:
                raise GeoError(
                    f"raster has {src.count} bands; a DEM has exactly one band of heights "
                    "(is this a colour image?)",
                    "file",
                )
            if src.colorinterp and src.colorinterp[0] == ColorInterp.palette:
                raise GeoError("raster is a palette colour image, not heights", "file")
            if src.crs is None:
                raise GeoError("raster has no CRS; a DEM must say where it is", "file")
            try:
                crs = CRS.from_user_input(src.crs.to_wkt())
            except Exception as exc:
                raise GeoError(f"raster CRS is unknown: {exc}", "file") from exc
            if not (crs.is_geographic or crs.is_projected):
                raise GeoError(f"raster CRS {crs.name!r} is not geographic or projected", "file")
            t = src.transform
            if t.b != 0 or t.d != 0 or t.e >= 0:
                raise GeoError("raster is rotated or not north-up", "file")
            raw = src.read(1, masked=False)
            nodata = nodata_override if nodata_override is not None else src.nodata
    except RasterioError as exc:
        raise GeoError(f"file is not a raster GDAL can read: {str(exc)[:120]}", "file") from exc
    mask = ~np.isfinite(raw)
    if nodata is not None and np.isfinite(nodata):
        mask |= raw == np.float64(nodata)  # compared in float64 (buffered, no copy)
    band = raw.astype(np.float32)  # no float64 copy: a 100 M cell grid stays within budget
    del raw
    band[mask] = np.nan
    return band, t, crs


def _to_metric(
    band: np.ndarray, t: Affine, crs: CRS, link: DatumLink, max_cells: int | None = None
) -> tuple[np.ndarray, Affine, CRS, bool]:
    """Resample a grid in degrees (or non-metre units) to the UTM zone of its centre, on
    the grid's own datum (a pure projection: no datum shift happens in the resampling)."""
    if is_metric_projected(crs):
        return band, t, crs, False
    lon, lat = link.to_wgs84(*outline(t, band.shape))
    rows, cols = band.shape
    left, top = t.c, t.f
    right, bottom = left + t.a * cols, top + t.e * rows
    utm = utm_crs_for(
        float(np.mean([lon.min(), lon.max()])), float(np.mean([lat.min(), lat.max()]))
    )
    if link.method == "none":
        dst_crs = utm
    else:
        base = crs.source_crs if crs.is_bound and crs.source_crs is not None else crs
        geo = base.geodetic_crs
        assert geo is not None
        zone = int(str(utm.to_epsg())[-2:])
        dst_crs = ProjectedCRS(
            UTMConversion(zone, "N" if str(utm.to_epsg()).startswith("326") else "S"),
            name=f"{geo.name} / UTM zone {zone}",
            geodetic_crs=geo,
        )
    dst_t, dw, dh = calculate_default_transform(crs, dst_crs, cols, rows, left, bottom, right, top)
    if max_cells is not None and dw * dh > max_cells:
        raise GeoError(
            f"resampled to metres the DEM would be {dw}x{dh} = {dw * dh:,} cells, over the "
            f"limit of {max_cells:,}",
            "file",
        )
    out = np.full((dh, dw), np.nan, dtype=np.float32)
    reproject(
        band,
        out,
        src_transform=t,
        src_crs=crs,
        dst_transform=dst_t,
        dst_crs=dst_crs,
        src_nodata=np.nan,
        dst_nodata=np.nan,
        resampling=Resampling.bilinear,
    )
    return out, dst_t, dst_crs, True


def grid_to_geotiff(grid: DemGrid) -> bytes:
    """Encode a grid as a deflate-compressed float32 GeoTIFF with NaN no-data."""
    rows, cols = grid.shape
    profile = {
        "driver": "GTiff",
        "width": cols,
        "height": rows,
        "count": 1,
        "dtype": "float32",
        "crs": grid.crs.to_wkt(),
        "transform": grid.transform,
        "nodata": float("nan"),
        "compress": "deflate",
        "predictor": 3,
        "tiled": True,
        "blockxsize": 256,
        "blockysize": 256,
    }
    with MemoryFile() as mem:
        with mem.open(**profile) as dst:
            dst.write(grid.heights, 1)
        return bytes(mem.read())


def grid_from_geotiff(blob: bytes, link: dict[str, Any] | None = None) -> DemGrid:
    """Decode a stored DEM blob with its stored datum link (a record from `DatumLink`)."""
    with open_geotiff(blob, "data") as src:
        crs = CRS.from_wkt(src.crs.to_wkt())
        heights = np.asarray(src.read(1), dtype=np.float32)
        stored = DatumLink.from_record(crs, link) if link else None
        if stored is not None:
            stored.forward()  # a record PROJ can no longer build is a GeoError here, not later
        return DemGrid(heights, src.transform, crs, stored)  # type: ignore[arg-type]


def prepare_dem(
    data: bytes,
    nodata_override: float | None = None,
    site: SiteTransformation | None = None,
    max_error_m: float = DEFAULT_MAX_ERROR_M,
    max_cells: int | None = None,
) -> PreparedDem:
    """Read an uploaded GeoTIFF, tie its datum to WGS84, normalise no-data, make it metric.

    The datum link is chosen (or refused) on the source CRS and the data's extent; a
    resampled grid keeps the same transformation, on a UTM projection of the same datum.
    `max_cells` caps the declared size of the upload and of its resampled grid.
    """
    if not data:
        raise GeoError("file is empty", "file")
    band, t, crs = _read_single_band(data, nodata_override, max_cells)
    src_label = crs.to_wkt()
    xs, ys = outline(t, band.shape)
    link = link_for(crs, xs, ys, site, max_error_m, field="file")
    band, t, metric, resampled = _to_metric(band, t, crs, link, max_cells)
    if resampled and link.method != "none":
        # the same transformation, reached through the pure UTM -> source re-projection
        link = link.through(metric, crs.source_crs if crs.is_bound and crs.source_crs else crs)
    elif resampled:
        link = link_for(metric, *outline(t, band.shape), field="file")
    if not np.isfinite(band).any():
        raise GeoError("raster holds no valid heights (all no-data)", "file")
    grid = DemGrid(band, t, metric, link)
    return PreparedDem(
        grid, grid_to_geotiff(grid), hashlib.sha256(data).hexdigest(), src_label, resampled
    )


def describe(grid: DemGrid) -> dict[str, object]:
    """The facts the API reports about a grid."""
    h = grid.heights
    finite = np.isfinite(h)
    unit = grid.crs.axis_info[0].unit_conversion_factor if grid.crs.axis_info else 1.0
    return {
        "width": int(h.shape[1]),
        "height": int(h.shape[0]),
        "resolution_m": [abs(grid.transform.a) * unit, abs(grid.transform.e) * unit],
        "transform": list(grid.transform)[:6],
        "bounds_wgs84": grid.bounds_wgs84(),
        "min_height_m": float(np.nanmin(h)),
        "max_height_m": float(np.nanmax(h)),
        "nodata_fraction": float(1.0 - finite.mean()),
    }
