"""A DEM's contour at one level (marching squares), clipped to a polygon: the floor of a
licence (its `min_elevation_m`) as lines on the ground.

Cells are the squares between four grid nodes (cell centres of the DEM); a node is "above"
when its height ≥ the level, an edge whose ends differ is crossed where linear
interpolation reaches the level, and a saddle cell (diagonal corners alike) is resolved by
the mean of its four corners. Cells with a no-data corner have no contour. The segments
are clipped to the polygon in the DEM's CRS and merged into polylines.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely

from app.geo.dem import DemGrid


def _crossings(a: np.ndarray, b: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Whether each edge a-b crosses the level, and where (0..1 from a)."""
    cross = (a >= level) != (b >= level)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, (level - a) / (b - a), np.nan)
    return cross, t


def _cells(z: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of the cells the contour crosses (all four corners known)."""
    up = z >= level
    fin = np.isfinite(z)
    ok = fin[:-1, :-1] & fin[:-1, 1:] & fin[1:, :-1] & fin[1:, 1:]
    u = up[:-1, :-1]
    cross = (u != up[:-1, 1:]) | (u != up[1:, :-1]) | (u != up[1:, 1:])
    return np.nonzero(cross & ok)


def segments(heights: np.ndarray, level: float) -> np.ndarray:
    """(k, 2, 2) contour segments of a grid in fractional (col, row) node coordinates."""
    z = np.asarray(heights, float)
    if z.ndim != 2 or min(z.shape) < 2:
        return np.zeros((0, 2, 2))
    r, c = _cells(z, level)
    tl, tr, bl, br = z[r, c], z[r, c + 1], z[r + 1, c], z[r + 1, c + 1]
    rows, cols = r.astype(float), c.astype(float)
    edges = []  # top, right, bottom, left: (crossed, x, y)
    for (a, b), horizontal, dx, dy in (
        ((tl, tr), True, 0.0, 0.0),
        ((tr, br), False, 1.0, 0.0),
        ((bl, br), True, 0.0, 1.0),
        ((tl, bl), False, 0.0, 0.0),
    ):
        x_cross, t = _crossings(a, b, level)
        x = cols + dx + (t if horizontal else 0.0)
        y = rows + dy + (0.0 if horizontal else t)
        edges.append((x_cross, x, y))
    count = sum(e[0].astype(int) for e in edges)
    pairs: list[tuple[np.ndarray, int, int]] = []
    two = count == 2
    for i in range(4):
        for j in range(i + 1, 4):
            pairs.append((two & edges[i][0] & edges[j][0], i, j))
    saddle = count == 4
    if saddle.any():
        centre_up = (tl + tr + bl + br) / 4 >= level
        same = centre_up == (tl >= level)  # TL and BR joined through the centre
        pairs += [(saddle & same, 0, 1), (saddle & same, 2, 3)]  # cut TR and BL off
        pairs += [(saddle & ~same, 0, 3), (saddle & ~same, 1, 2)]  # cut TL and BR off
    out = []
    for mask, i, j in pairs:
        if mask.any():
            p = np.column_stack([edges[i][1][mask], edges[i][2][mask]])
            q = np.column_stack([edges[j][1][mask], edges[j][2][mask]])
            out.append(np.stack([p, q], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def _clip(segs: np.ndarray, poly: Any) -> Any:
    """The segments' parts inside the polygon, merged into lines (segments wholly inside
    are kept as they are; only those that reach its boundary are cut)."""
    lines = shapely.linestrings(segs)
    shapely.prepare(poly)
    inside = shapely.within(lines, poly)
    cut = shapely.intersection(lines[~inside], poly)
    parts = shapely.get_parts(np.concatenate([lines[inside], cut]))
    parts = parts[(shapely.get_type_id(parts) == 1) & ~shapely.is_empty(parts)]  # no points
    return shapely.line_merge(shapely.multilinestrings(parts))


def contour_in_polygon(
    grid: DemGrid, level: float, rings_xy: list[np.ndarray], pad_cells: int = 2
) -> list[np.ndarray]:
    """Polylines ((k, 2) DEM CRS x, y) of the grid's contour at `level` inside the polygon
    whose rings (shell first, then holes) are in the DEM's CRS."""
    poly = shapely.Polygon(rings_xy[0], rings_xy[1:])
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    x0, y0, x1, y1 = poly.bounds
    cs, rs = grid.to_colrow(np.array([x0, x1, x0, x1]), np.array([y0, y0, y1, y1]))
    rows, cols = grid.shape
    c0 = max(int(np.floor(cs.min())) - pad_cells, 0)
    c1 = min(int(np.ceil(cs.max())) + pad_cells, cols - 1)
    r0 = max(int(np.floor(rs.min())) - pad_cells, 0)
    r1 = min(int(np.ceil(rs.max())) + pad_cells, rows - 1)
    if c1 - c0 < 1 or r1 - r0 < 1:
        return []
    seg = segments(grid.heights[r0 : r1 + 1, c0 : c1 + 1], level)
    if not len(seg):
        return []
    col, row = seg[..., 0] + c0 + 0.5, seg[..., 1] + r0 + 0.5  # node = cell centre
    t = grid.transform
    x = t.a * col + t.b * row + t.c
    y = t.d * col + t.e * row + t.f
    clipped = _clip(np.stack([x, y], axis=-1), poly)
    return [np.asarray(g.coords) for g in _lines(clipped) if len(g.coords) > 1]


def _lines(geom: Any) -> list[Any]:
    """The LineStrings of a geometry (collections flattened; points dropped)."""
    if geom.is_empty:
        return []
    if geom.geom_type == "LineString":
        return [geom]
    if hasattr(geom, "geoms"):
        return [g for part in geom.geoms for g in _lines(part)]
    return []


def floor_contour_lonlat(
    grid: DemGrid, level: float, rings_lonlat: list[np.ndarray]
) -> list[np.ndarray]:
    """The contour at `level` inside one polygon part given in WGS84 lon/lat rings, as
    lon/lat polylines."""
    rings_xy = [np.column_stack(grid.link.from_wgs84(r[:, 0], r[:, 1])) for r in rings_lonlat]
    out = []
    for line in contour_in_polygon(grid, level, rings_xy):
        lon, lat = grid.link.to_wgs84(line[:, 0], line[:, 1])
        out.append(np.column_stack([lon, lat]))
    return out
