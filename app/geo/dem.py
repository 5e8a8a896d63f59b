"""Elevation models: GeoTIFF ingest into a stored metric COG, grids and bilinear sampling."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from affine import Affine
from pyproj import CRS
from pyproj.crs import ProjectedCRS
from pyproj.crs.coordinate_operation import UTMConversion
from rasterio.enums import ColorInterp
from rasterio.errors import RasterioError
from rasterio.io import DatasetReader
from rasterio.warp import calculate_default_transform

from app.geo.crs import is_metric_projected, utm_crs_for
from app.geo.datums import DEFAULT_MAX_ERROR_M, DatumLink, SiteTransformation, link_for
from app.geo.dem_store import Stats, gdal_env, normalise, staging_profile, to_cog, warp, workdir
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
    """A DEM ready to store: its COG blob and what describes it (no decoded grid held)."""

    blob: bytes
    sha256: str
    source_crs: str
    resampled: bool
    crs: CRS
    transform: Affine
    shape: tuple[int, int]
    link: DatumLink
    facts: dict[str, object]

    @property
    def grid(self) -> DemGrid:
        """The whole grid decoded from the blob (for small DEMs: tests, the demo)."""
        return grid_from_geotiff(self.blob, self.link.record())


def _check_source(src: DatasetReader) -> CRS:
    """A DEM is one band of heights, with a CRS, north-up; its CRS."""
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
    return crs


def _metric_target(
    t: Affine, shape: tuple[int, int], crs: CRS, link: DatumLink, max_cells: int | None
) -> tuple[CRS, Affine, int, int]:
    """The UTM grid (zone of the centre, on the grid's own datum: a pure projection, no
    datum shift in the resampling) for a grid in degrees or non-metre units."""
    lon, lat = link.to_wgs84(*outline(t, shape))
    rows, cols = shape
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
    return dst_crs, dst_t, int(dh), int(dw)


def grid_to_geotiff(grid: DemGrid) -> bytes:
    """Encode a grid as the stored COG (tiled, compressed, with overviews)."""
    rows, cols = grid.shape
    with gdal_env(), workdir() as tmp:
        staged = Path(tmp) / "grid.tif"
        prof = staging_profile(grid.crs, grid.transform, rows, cols)
        with rasterio.open(staged, "w", **prof) as dst:
            dst.write(np.asarray(grid.heights, dtype=np.float32), 1)
        return to_cog(staged, Path(tmp) / "cog.tif")


def grid_from_geotiff(blob: bytes | Path, link: dict[str, Any] | None = None) -> DemGrid:
    """Decode a whole stored DEM blob with its stored datum link (a record from `DatumLink`)."""
    with open_geotiff(blob, "data") as src:
        crs = CRS.from_wkt(src.crs.to_wkt())
        heights = np.asarray(src.read(1), dtype=np.float32)
        stored = stored_link(crs, link)
        return DemGrid(heights, src.transform, crs, stored)  # type: ignore[arg-type]


def stored_link(crs: CRS, link: dict[str, Any] | None) -> DatumLink | None:
    """The stored datum link of a DEM (None: none recorded, the policy chooses)."""
    stored = DatumLink.from_record(crs, link) if link else None
    if stored is not None:
        stored.forward()  # a record PROJ can no longer build is a GeoError here, not later
    return stored


def prepare_dem(
    data: bytes | Path,
    nodata_override: float | None = None,
    site: SiteTransformation | None = None,
    max_error_m: float = DEFAULT_MAX_ERROR_M,
    max_cells: int | None = None,
) -> PreparedDem:
    """Read an uploaded GeoTIFF (bytes, or the path of the spooled upload), tie its datum
    to WGS84, normalise no-data, make it metric, store it as a COG, strip by strip.

    The datum link is chosen (or refused) on the source CRS and the data's extent; a
    resampled grid keeps the same transformation, on a UTM projection of the same datum.
    `max_cells` caps the declared size of the upload and of its resampled grid.
    """
    if not isinstance(data, Path) and not data:
        raise GeoError("file is empty", "file")
    with gdal_env(), workdir() as tmp:
        staged = Path(tmp) / "staged.tif"
        try:
            with open_geotiff(data, "file", max_cells) as src:
                crs = _check_source(src)
                t, shape = src.transform, (src.height, src.width)
                nodata = nodata_override if nodata_override is not None else src.nodata
                link = link_for(crs, *outline(t, shape), site, max_error_m, field="file")
                resampled = not is_metric_projected(crs)
                target = _metric_target(t, shape, crs, link, max_cells) if resampled else None
                stats = normalise(src, nodata, staged, crs)
            metric = crs
            if target is not None:
                metric, t, rows, cols = target
                shape = (rows, cols)
                warped = Path(tmp) / "warped.tif"
                stats = warp(staged, warped, metric, t, rows, cols)
                staged.unlink()
                staged = warped
        except RasterioError as exc:
            raise GeoError(f"file is not a raster GDAL can read: {str(exc)[:120]}", "file") from exc
        if not stats.finite:
            raise GeoError("raster holds no valid heights (all no-data)", "file")
        blob = to_cog(staged, Path(tmp) / "cog.tif")
    if resampled and link.method != "none":
        # the same transformation, reached through the pure UTM -> source re-projection
        link = link.through(metric, crs.source_crs if crs.is_bound and crs.source_crs else crs)
    elif resampled:
        link = link_for(metric, *outline(t, shape), field="file")
    return PreparedDem(
        blob,
        hashlib.sha256(blob).hexdigest(),
        crs.to_wkt(),
        resampled,
        metric,
        t,
        shape,
        link,
        facts_of(metric, t, shape, link, stats),
    )


def facts_of(
    crs: CRS, t: Affine, shape: tuple[int, int], link: DatumLink, stats: Stats
) -> dict[str, object]:
    """The facts the API reports about a stored grid."""
    unit = crs.axis_info[0].unit_conversion_factor if crs.axis_info else 1.0
    lon, lat = link.to_wgs84(*outline(t, shape, 32))
    return {
        "width": int(shape[1]),
        "height": int(shape[0]),
        "resolution_m": [abs(t.a) * unit, abs(t.e) * unit],
        "transform": list(t)[:6],
        "bounds_wgs84": [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())],
        "min_height_m": stats.lo,
        "max_height_m": stats.hi,
        "nodata_fraction": float(1.0 - stats.finite / stats.total) if stats.total else 1.0,
    }


def describe(grid: DemGrid) -> dict[str, object]:
    """The facts the API reports about a grid."""
    stats = Stats()
    stats.add(grid.heights)
    return facts_of(grid.crs, grid.transform, grid.shape, grid.link, stats)
