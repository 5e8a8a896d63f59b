"""Volumes moved between two surveys, inside and outside a licence and below its floor.

The two surfaces are brought onto one common grid: the lattice of the finer DEM (its own
metric CRS, its cells untouched; block-averaged by a whole factor when the mine's area
would exceed the cell cap), cut to the licence's bounding box grown by the cross-border
radius. The other DEM is sampled bilinearly at the common cells' centres through WGS84,
each DEM with its own stored datum link, so a survey in another CRS or datum lands where
its own transformation puts it (never through a transformation PROJ would pick today).

Regions are rasterized by the cell-centre rule (rasterio `all_touched=False`: a cell
belongs to a polygon when its centre lies inside). Cell areas are true ground areas: the
grid's projected cell area divided by the CRS's areal scale at the mine (about 0.9992 on
a UTM central meridian). Volumes count the cells whose change exceeds the noise threshold
(a level of detection), where both surfaces have data:

- cut = sum of max(before - after, 0) x cell area, fill = sum of max(after - before, 0);
- below the floor (inside the licence, each part with its own floor) =
  sum of max(min(before, floor) - after, 0) x cell area over the cut cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from affine import Affine
from pyproj import CRS, Geod
from rasterio.features import rasterize
from scipy.ndimage import map_coordinates
from shapely.geometry import MultiPolygon, Polygon

from app.geo.datums import DatumLink
from app.geo.dem import DemGrid, outline
from app.geo.errors import GeoError

DEFAULT_MAX_CELLS = 4_000_000
_CHUNK = 262_144
_GEOD = Geod(ellps="WGS84")


@dataclass(frozen=True)
class CommonGrid:
    """The grid both surfaces are compared on: the finer DEM's lattice, cut to the mine."""

    transform: Affine
    shape: tuple[int, int]
    crs: CRS
    link: DatumLink
    cell_area_m2: float  # true ground area of one cell
    factor: int  # finer DEM cells per common cell along an axis (1 = native)

    @property
    def resolution_m(self) -> float:
        """Cell size in the grid's CRS units (metres)."""
        return float(abs(self.transform.a))

    def centres(self, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
        """CRS coordinates of the cell centres of rows r0..r1 (raveled)."""
        cols = np.arange(self.shape[1]) + 0.5
        rows = np.arange(r0, r1) + 0.5
        gc, gr = np.meshgrid(cols, rows)
        t = self.transform
        return (t.c + t.a * gc).ravel(), (t.f + t.e * gr).ravel()

    def bounds_wgs84(self) -> list[float]:
        """[west, south, east, north] in degrees."""
        lon, lat = self.link.to_wgs84(*outline(self.transform, self.shape, 32))
        return [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())]


@dataclass(frozen=True)
class RegionVolumes:
    """What moved in one region: volumes in m³ and areas in m²."""

    cut_m3: float
    fill_m3: float
    changed_area_m2: float  # cells with |after - before| > the noise threshold
    area_m2: float  # the region's ground area
    covered_area_m2: float  # of it, where both surfaces have data
    median_dz_m: float | None  # median of after - before over the covered cells


@dataclass(frozen=True)
class VolumeResult:
    """Volumes per region and the difference grid (after - before, NaN = no data)."""

    grid: CommonGrid
    dz: np.ndarray
    inside: RegionVolumes
    outside: RegionVolumes
    below_floor_cut_m3: float | None  # None when no part of the licence has a floor
    noise_threshold_m: float


def to_grid_crs(geom: Polygon | MultiPolygon, link: DatumLink) -> Polygon | MultiPolygon:
    """A WGS84 (lon, lat) geometry in the link's CRS (edges densified to ~1e-4 degrees)."""
    dense = shapely.segmentize(geom, 1e-4)
    return shapely.transform(dense, lambda xy: np.column_stack(link.from_wgs84(xy[:, 0], xy[:, 1])))


def areal_scale(link: DatumLink, x: float, y: float, half_m: float = 50.0) -> float:
    """Projected area over ground (ellipsoid) area for a small square at (x, y)."""
    xs = np.array([x - half_m, x + half_m, x + half_m, x - half_m])
    ys = np.array([y - half_m, y - half_m, y + half_m, y + half_m])
    lon, lat = link.to_wgs84(xs, ys)
    ground, _ = _GEOD.polygon_area_perimeter(lon, lat)
    return float((2 * half_m) ** 2 / abs(ground))


def _cell_area(g: DemGrid) -> float:
    """Projected area of one cell of a DEM."""
    return abs(g.transform.a * g.transform.e)


def _block_mean(h: np.ndarray, f: int) -> np.ndarray:
    """Mean over f x f blocks (a block with any no-data cell is no data); pads with NaN."""
    if f == 1:
        return h
    rows, cols = h.shape
    pr, pc = -rows % f, -cols % f
    p = np.pad(h, ((0, pr), (0, pc)), constant_values=np.nan)
    return p.reshape(p.shape[0] // f, f, p.shape[1] // f, f).mean(axis=(1, 3))


def common_grid(
    fine: DemGrid, other: DemGrid, area: Polygon | MultiPolygon, max_cells: int
) -> tuple[CommonGrid, tuple[int, int, int, int]]:
    """The common grid over `area` (in `fine`'s CRS) on `fine`'s lattice, and the window
    (r0, r1, c0, c1) of `fine` it covers; GeoError when the DEMs do not overlap there."""
    minx, miny, maxx, maxy = area.bounds
    # the other DEM's extent, in the fine DEM's CRS (through WGS84 and both links)
    ox, oy = fine.link.from_wgs84(*other.link.to_wgs84(*outline(other.transform, other.shape)))
    minx, miny = max(minx, float(np.min(ox))), max(miny, float(np.min(oy)))
    maxx, maxy = min(maxx, float(np.max(ox))), min(maxy, float(np.max(oy)))
    t = fine.transform
    rows, cols = fine.shape
    c0 = max(0, int(np.floor((minx - t.c) / t.a)))
    c1 = min(cols, int(np.ceil((maxx - t.c) / t.a)))
    r0 = max(0, int(np.floor((maxy - t.f) / t.e)))
    r1 = min(rows, int(np.ceil((miny - t.f) / t.e)))
    if c1 <= c0 or r1 <= r0:
        raise GeoError("the two surfaces do not overlap over the mine's area", "after")
    cells = (r1 - r0) * (c1 - c0)
    f = max(1, int(np.ceil(np.sqrt(cells / max_cells))))
    shape = (-(-(r1 - r0) // f), -(-(c1 - c0) // f))
    gt = Affine(t.a * f, 0.0, t.c + t.a * c0, 0.0, t.e * f, t.f + t.e * r0)
    cx, cy = gt.c + gt.a * shape[1] / 2, gt.f + gt.e * shape[0] / 2
    cell = abs(gt.a * gt.e) / areal_scale(fine.link, cx, cy)
    grid = CommonGrid(gt, shape, fine.crs, fine.link, cell, f)
    return grid, (r0, r1, c0, c1)


def _same_frame(crs_a: CRS, a: DatumLink, crs_b: CRS, b: DatumLink) -> bool:
    """True when two grids share a CRS and the exact transformation to WGS84."""
    return (a.definition, a.via) == (b.definition, b.via) and crs_a == crs_b


def sample_onto(dem: DemGrid, grid: CommonGrid) -> np.ndarray:
    """A DEM's heights at the common grid's cell centres (bilinear; NaN off the DEM or
    next to its no-data; its outermost half cells are used)."""
    fac = max(1, int(np.floor(grid.resolution_m / np.sqrt(_cell_area(dem)) + 1e-9)))
    h = _block_mean(dem.heights.astype(np.float64), fac)
    t = dem.transform * Affine.scale(fac)
    same = _same_frame(dem.crs, dem.link, grid.crs, grid.link)
    inv = ~t
    out = np.full(grid.shape[0] * grid.shape[1], np.nan)
    step = max(1, _CHUNK // grid.shape[1])
    for r0 in range(0, grid.shape[0], step):
        r1 = min(grid.shape[0], r0 + step)
        x, y = grid.centres(r0, r1)
        if not same:
            x, y = dem.link.from_wgs84(*grid.link.to_wgs84(x, y))
        col = inv.a * x + inv.b * y + inv.c - 0.5
        row = inv.d * x + inv.e * y + inv.f - 0.5
        ok = (col >= -0.5) & (row >= -0.5) & (col <= h.shape[1] - 0.5) & (row <= h.shape[0] - 0.5)
        cc = np.clip(col, 0, h.shape[1] - 1)
        rr = np.clip(row, 0, h.shape[0] - 1)
        v = map_coordinates(h, [rr, cc], order=1, mode="nearest")
        out[r0 * grid.shape[1] : r1 * grid.shape[1]] = np.where(ok, v, np.nan)
    return out.reshape(grid.shape)


def _mask(shapes: list, grid: CommonGrid) -> np.ndarray:
    """Cells whose centre lies inside any of the shapes."""
    if not shapes:
        return np.zeros(grid.shape, bool)
    burnt = rasterize(
        [(s, 1) for s in shapes], grid.shape, transform=grid.transform, all_touched=False
    )
    return burnt.astype(bool)


def _parts(geom: Polygon | MultiPolygon) -> list[Polygon]:
    """The polygon parts in order."""
    return list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]


def _region(
    dz: np.ndarray, mask: np.ndarray, area: float, cell: float, noise: float
) -> RegionVolumes:
    """Volumes of one region from the difference grid."""
    d = dz[mask]
    d = d[np.isfinite(d)]
    moved = np.abs(d) > noise
    return RegionVolumes(
        cut_m3=float(np.sum(np.where(moved & (d < 0), -d, 0.0)) * cell),
        fill_m3=float(np.sum(np.where(moved & (d > 0), d, 0.0)) * cell),
        changed_area_m2=float(np.count_nonzero(moved) * cell),
        area_m2=area,
        covered_area_m2=float(d.size * cell),
        median_dz_m=float(np.median(d)) if d.size else None,
    )


def compute_volumes(
    before: DemGrid,
    after: DemGrid,
    licence_wgs84: Polygon | MultiPolygon,
    radius_m: float,
    part_floors_m: list[float | None] | None = None,
    noise_threshold_m: float = 0.5,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> VolumeResult:
    """Cut and fill inside the licence, outside it within `radius_m`, and below the floor."""
    fine_is_after = _cell_area(after) <= _cell_area(before)
    fine, other = (after, before) if fine_is_after else (before, after)
    parts = _parts(licence_wgs84)
    licence = to_grid_crs(licence_wgs84, fine.link)
    zone = licence.buffer(radius_m) if radius_m > 0 else licence
    grid, (r0, r1, c0, c1) = common_grid(fine, other, zone, max_cells)
    f = grid.factor
    fine_h = _block_mean(fine.heights[r0:r1, c0:c1].astype(np.float64), f)[
        : grid.shape[0], : grid.shape[1]
    ]
    other_h = sample_onto(other, grid)
    b, a = (other_h, fine_h) if fine_is_after else (fine_h, other_h)
    dz = a - b
    inside = _mask([licence], grid)
    ring = _mask([zone], grid) & ~inside
    scale = areal_scale(grid.link, *licence.centroid.coords[0])
    res_in = _region(dz, inside, licence.area / scale, grid.cell_area_m2, noise_threshold_m)
    out_area = zone.difference(licence).area / scale
    res_out = _region(dz, ring, out_area, grid.cell_area_m2, noise_threshold_m)
    below = None
    floors = list(part_floors_m or [])
    pairs = [(to_grid_crs(p, fine.link), fl) for p, fl in zip(parts, floors, strict=False)]
    pairs = [(p, float(fl)) for p, fl in pairs if fl is not None and np.isfinite(fl)]
    if pairs:
        floor = rasterize(
            pairs,
            grid.shape,
            transform=grid.transform,
            all_touched=False,
            fill=np.nan,
            dtype="float64",
        )
        ok = inside & np.isfinite(floor) & np.isfinite(dz) & (-dz > noise_threshold_m)
        removed = np.maximum(np.minimum(b, floor) - a, 0.0)
        below = float(np.sum(removed[ok]) * grid.cell_area_m2)
    return VolumeResult(grid, dz.astype(np.float32), res_in, res_out, below, noise_threshold_m)
