"""A base DEM with survey patches composed into one grid (issue 19, terrain that changes).

The composite lies on the base window's extent and CRS, at the finest resolution among the
layers that intersect it (capped at `max_cells`, coarsened evenly). The base is resampled
onto it bilinearly (a pure resampling in one CRS); each patch, oldest first, is sampled
bilinearly at the composite's cell centres, carried from the base CRS to the patch's CRS
through WGS84 with each DEM's own datum link (never PROJ's ballpark between two datums).
A patch replaces the cells of its footprint: where it has data, and its interior no-data
holes, filled from its nearest valid cell (its no-data outside keeps what lies under it).
Its outer edge is blended linearly over `blend_cells` cells of its inside, by the Euclidean
distance from the edge of its footprint. A patch wholly inside a newer one's fully-valid
area is skipped (`hidden`). Heights are used as each DEM gives
them: no vertical datum is converted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from affine import Affine
from rasterio.enums import Resampling
from rasterio.warp import reproject
from scipy.ndimage import binary_fill_holes, distance_transform_edt

from app.geo.datums import DatumLink
from app.geo.dem import DemGrid, outline

MAX_CELLS = 16_000_000
EXACT_CELLS = 1_000_000  # up to this many cells a patch's coordinates are transformed each
CONTROL_STEP = 8  # beyond: exactly every 8th cell, bilinear between (smooth to < 1e-6 m)
_CHUNK_ROWS = 256

Box = tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max) in the base CRS


@dataclass(frozen=True)
class Plan:
    """The composite grid for a base window and its patches."""

    transform: Affine
    shape: tuple[int, int]
    used: tuple[bool, ...]  # per patch: its data intersects the base window
    cell_m: tuple[float, float]  # (x, y) cell size in the base CRS
    resampled: bool  # False: the base window's own grid (no patch finer than it)

    @property
    def cells(self) -> int:
        """Number of cells."""
        return self.shape[0] * self.shape[1]


def extent(transform: Affine, shape: tuple[int, int]) -> Box:
    """A grid's full extent in its CRS."""
    (rows, cols) = shape
    xs, ys = (
        (transform.c, transform.c + transform.a * cols),
        (transform.f, transform.f + transform.e * rows),
    )
    return min(xs), min(ys), max(xs), max(ys)


def boxes_overlap(a: Box, b: Box) -> bool:
    """True when two boxes share some area."""
    return a[0] < b[2] and a[2] > b[0] and a[1] < b[3] and a[3] > b[1]


def valid_box_in(link: DatumLink, patch: DemGrid) -> Box | None:
    """Bounding box, in the CRS of `link` (the base's), of the patch's cells with data
    (None: it has none)."""
    ok = np.isfinite(patch.heights)
    rows = np.flatnonzero(ok.any(axis=1))
    cols = np.flatnonzero(ok.any(axis=0))
    if rows.size == 0:
        return None
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    sub = patch.transform * Affine.translation(c0, r0)
    xs, ys = outline(sub, (r1 - r0, c1 - c0), 32)
    lon, lat = patch.link.to_wgs84(xs, ys)
    bx, by = link.from_wgs84(lon, lat)
    if not (np.isfinite(bx).all() and np.isfinite(by).all()):
        return None
    return float(bx.min()), float(by.min()), float(bx.max()), float(by.max())


def overlaps(base: DemGrid, patch: DemGrid) -> bool:
    """True when the patch's data intersects the base grid's extent."""
    box = valid_box_in(base.link, patch)
    return box is not None and boxes_overlap(box, extent(base.transform, base.shape))


def cell_size_in(base: DemGrid, patch: DemGrid) -> float:
    """The patch's finer cell side, measured in the base CRS at the patch's centre."""
    t, (rows, cols) = patch.transform, patch.shape
    cx, cy = t.c + t.a * cols / 2, t.f + t.e * rows / 2
    xs = np.array([cx, cx + t.a, cx])
    ys = np.array([cy, cy, cy + t.e])
    bx, by = base.link.from_wgs84(*patch.link.to_wgs84(xs, ys))
    dx = math.hypot(bx[1] - bx[0], by[1] - by[0])
    dy = math.hypot(bx[2] - bx[0], by[2] - by[0])
    return min(dx, dy)


def _solid(patch: DemGrid) -> tuple[Affine, tuple[int, int]] | None:
    """The bounding grid of a patch's data when its footprint fills it (no no-data but
    interior holes), else None."""
    valid = np.isfinite(patch.heights)
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    if rows.size == 0:
        return None
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    if not binary_fill_holes(valid[r0:r1, c0:c1]).all():
        return None
    return patch.transform * Affine.translation(c0, r0), (r1 - r0, c1 - c0)


def covers(link: DatumLink, box: Box, newer: DemGrid, margin_cells: float) -> bool:
    """True when `box` (in the CRS of `link`) lies inside the newer patch's solid data,
    `margin_cells` of its cells clear of its edge."""
    solid = _solid(newer)
    if solid is None:
        return False
    t, shape = solid
    w, h = box[2] - box[0], box[3] - box[1]
    xs, ys = outline(Affine(max(w, 1e-9), 0.0, box[0], 0.0, -max(h, 1e-9), box[3]), (1, 1), 32)
    px, py = newer.link.from_wgs84(*link.to_wgs84(xs, ys))
    px, py = np.asarray(px), np.asarray(py)
    x0, y0, x1, y1 = extent(t, shape)
    m = margin_cells * max(abs(t.a), abs(t.e))
    inside = (px >= x0 + m) & (px <= x1 - m) & (py >= y0 + m) & (py <= y1 - m)
    return bool(np.isfinite(px).all() and np.isfinite(py).all() and inside.all())


def hidden(
    base: DemGrid, patches: list[DemGrid], used: tuple[bool, ...], blend_cells: int
) -> tuple[bool, ...]:
    """Per patch (oldest first): its data's bounds lie inside a newer used patch's solid
    data (clear of that one's blended edge), so nothing of it shows."""
    margin = blend_cells + 2.0
    out = []
    for i, (p, u) in enumerate(zip(patches, used, strict=True)):
        box = valid_box_in(base.link, p) if u else None
        if box is None:
            out.append(False)
            continue
        base_cell = max(abs(base.transform.a), abs(base.transform.e))
        out.append(
            any(
                covers(base.link, box, q, max(margin, margin * base_cell / _cell(q)))
                for q, uq in zip(patches[i + 1 :], used[i + 1 :], strict=True)
                if uq
            )
        )
    return tuple(out)


def _cell(g: DemGrid) -> float:
    """A grid's larger cell side."""
    return max(abs(g.transform.a), abs(g.transform.e))


def plan(
    base: DemGrid, patches: list[DemGrid], max_cells: int = MAX_CELLS, blend_cells: int = 3
) -> Plan:
    """The composite's grid: the base window at the finest resolution of the patches that
    intersect it and are not `hidden` under newer ones (those are not used)."""
    used = tuple(overlaps(base, p) for p in patches)
    hide = hidden(base, patches, used, blend_cells)
    used = tuple(u and not x for u, x in zip(used, hide, strict=True))
    ba, be = abs(base.transform.a), abs(base.transform.e)
    finest = min([cell_size_in(base, p) for p, u in zip(patches, used, strict=True) if u] or [ba])
    if finest >= min(ba, be) * (1 - 1e-9):
        return Plan(base.transform, base.shape, used, (ba, be), False)
    x0, y0, x1, y1 = extent(base.transform, base.shape)
    w, h = x1 - x0, y1 - y0
    r = max(finest, math.sqrt(w * h / max_cells))  # coarsened evenly past the cap
    cols = max(1, round(w / r))
    rows = max(1, round(h / r))
    while cols * rows > max_cells:
        r *= 1.001
        cols, rows = max(1, round(w / r)), max(1, round(h / r))
    if cols <= base.shape[1] and rows <= base.shape[0]:
        return Plan(base.transform, base.shape, used, (ba, be), False)
    t = Affine(w / cols, 0.0, x0, 0.0, -h / rows, y1)
    return Plan(t, (rows, cols), used, (w / cols, h / rows), True)


def _resample_base(base: DemGrid, p: Plan) -> np.ndarray:
    """The base's heights on the plan's grid (a bilinear resampling within one CRS)."""
    if not p.resampled:
        return np.array(base.heights, dtype=np.float32, copy=True)
    out = np.full(p.shape, np.nan, dtype=np.float32)
    reproject(
        np.ascontiguousarray(base.heights, dtype=np.float32),
        out,
        src_transform=base.transform,
        src_crs=base.crs,
        dst_transform=p.transform,
        dst_crs=base.crs,
        src_nodata=np.nan,
        dst_nodata=np.nan,
        resampling=Resampling.bilinear,
    )
    return out


def _span(lo: float, hi: float, origin: float, step: float, n: int) -> tuple[int, int]:
    """The index range [i0, i1) of cells whose centres lie within lo..hi (one cell margin)."""
    a, b = sorted(((lo - origin) / step, (hi - origin) / step))
    return max(0, int(math.floor(a)) - 1), min(n, int(math.ceil(b)) + 1)


def _densify(ctrl: np.ndarray, ri: np.ndarray, ci: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Bilinear interpolation of values known at control rows `ri` and columns `ci`."""
    along = np.empty((len(ri), cols))
    cc = np.arange(cols)
    for k in range(len(ri)):
        along[k] = np.interp(cc, ci, ctrl[k])
    out = np.empty((rows, cols))
    rr = np.arange(rows)
    j = np.clip(np.searchsorted(ri, rr, side="right") - 1, 0, max(len(ri) - 2, 0))
    if len(ri) == 1:
        out[:] = along[0]
        return out
    f = ((rr - ri[j]) / (ri[j + 1] - ri[j]))[:, None]
    out[:] = along[j] * (1 - f) + along[j + 1] * f
    return out


def _patch_xy(
    base: DemGrid, patch: DemGrid, t: Affine, rows: int, cols: int
) -> tuple[np.ndarray, np.ndarray]:
    """Patch-CRS coordinates of the cell centres of a (rows, cols) grid at `t` in the base
    CRS, through WGS84 with both datum links (exact at control cells, bilinear between)."""
    step = 1 if rows * cols <= EXACT_CELLS else CONTROL_STEP
    ri = np.unique(np.r_[np.arange(0, rows, step), rows - 1])
    ci = np.unique(np.r_[np.arange(0, cols, step), cols - 1])
    cc, rr = np.meshgrid(ci + 0.5, ri + 0.5)
    bx, by = t.c + t.a * cc, t.f + t.e * rr
    px, py = patch.link.from_wgs84(*base.link.to_wgs84(bx.ravel(), by.ravel()))
    px, py = np.asarray(px).reshape(bx.shape), np.asarray(py).reshape(by.shape)
    if step == 1:
        return px, py
    return _densify(px, ri, ci, rows, cols), _densify(py, ri, ci, rows, cols)


def sample_patch(base: DemGrid, patch: DemGrid, p: Plan) -> tuple[tuple[int, int], np.ndarray]:
    """The patch's bilinear heights on the part of the plan's grid around its data: the
    (row, col) offset of that part and its heights (NaN where the patch has none)."""
    box = valid_box_in(base.link, patch)
    if box is None:
        return (0, 0), np.full((0, 0), np.nan, dtype=np.float32)
    t, (rows, cols) = p.transform, p.shape
    c0, c1 = _span(box[0], box[2], t.c, t.a, cols)
    r0, r1 = _span(box[1], box[3], t.f, t.e, rows)
    if c1 <= c0 or r1 <= r0:
        return (0, 0), np.full((0, 0), np.nan, dtype=np.float32)
    sub = t * Affine.translation(c0, r0)
    out = np.empty((r1 - r0, c1 - c0), dtype=np.float32)
    for a in range(0, r1 - r0, _CHUNK_ROWS):
        b = min(r1 - r0, a + _CHUNK_ROWS)
        px, py = _patch_xy(base, patch, sub * Affine.translation(0, a), b - a, c1 - c0)
        out[a:b] = patch.sample(px.ravel(), py.ravel()).reshape(px.shape)
    return (r0, c0), out


def blend_weight(valid: np.ndarray, blend_cells: int) -> np.ndarray:
    """Per cell, the patch's weight: 0 off its data, rising linearly over `blend_cells`
    cells inside its edge (distance 1 on the edge cell: 1/(n+1), ..., n/(n+1)), then 1."""
    if blend_cells <= 0:
        return valid.astype(np.float32)
    d = distance_transform_edt(np.pad(valid, 1, constant_values=False))[1:-1, 1:-1]
    return np.clip(d / (blend_cells + 1), 0.0, 1.0).astype(np.float32)


def compose(
    base: DemGrid, patches: list[DemGrid], blend_cells: int = 3, max_cells: int = MAX_CELLS
) -> DemGrid:
    """The base window with its patches (oldest first; newer over older), see the module
    docstring; the base itself when no patch intersects it."""
    return compose_with_sigma(base, patches, [0.0] * (len(patches) + 1), blend_cells, max_cells)[0]


def fill_holes(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A patch's footprint (its cells with data, interior no-data holes included) and its
    heights with each hole cell given the nearest valid cell's height."""
    valid = np.isfinite(h)
    foot = binary_fill_holes(valid)
    holes = foot & ~valid
    if not holes.any():
        return valid, h
    idx = distance_transform_edt(~valid, return_distances=False, return_indices=True)
    filled = h.copy()
    filled[holes] = h[idx[0][holes], idx[1][holes]]
    return foot, filled


def compose_with_sigma(
    base: DemGrid,
    patches: list[DemGrid],
    sigmas: list[float],
    blend_cells: int = 3,
    max_cells: int = MAX_CELLS,
) -> tuple[DemGrid, np.ndarray | None]:
    """`compose`, with each cell's vertical 1-sigma blended like the heights from the
    layers' own (`sigmas`: the base's, then each patch's); (the base, None) when no patch
    intersects it. Interior no-data holes of a patch take its nearest valid height (the
    old surface never shows through a hole in a new survey); only its outer edge blends."""
    p = plan(base, patches, max_cells, blend_cells)
    if not any(p.used):
        return base, None
    out = _resample_base(base, p)
    sig = np.full(p.shape, sigmas[0], dtype=np.float32)
    for patch, used, s in zip(patches, p.used, sigmas[1:], strict=True):
        if not used:
            continue
        (r0, c0), h = sample_patch(base, patch, p)
        if h.size == 0 or not np.isfinite(h).any():
            continue
        foot, h = fill_holes(h)
        # the window's border is not the patch's edge: only its own outer edge is blended
        w = _edge_weight(foot, blend_cells, (r0, c0), p.shape)
        view = out[r0 : r0 + h.shape[0], c0 : c0 + h.shape[1]]
        under = np.where(np.isfinite(view), view, h)
        mixed = under + w * (np.where(foot, h, under) - under)
        view[foot] = mixed[foot]
        sv = sig[r0 : r0 + h.shape[0], c0 : c0 + h.shape[1]]
        sv[foot] = (sv + w * (s - sv))[foot]
    return DemGrid(out, p.transform, base.crs, base.link), sig


def _edge_weight(
    valid: np.ndarray, blend_cells: int, at: tuple[int, int], shape: tuple[int, int]
) -> np.ndarray:
    """`blend_weight`, where valid cells on the composite's own border continue outward."""
    if blend_cells <= 0:
        return valid.astype(np.float32)
    r0, c0 = at
    rows, cols = valid.shape
    pad = [
        (0 if r0 > 0 else blend_cells + 1, 0 if r0 + rows < shape[0] else blend_cells + 1),
        (0 if c0 > 0 else blend_cells + 1, 0 if c0 + cols < shape[1] else blend_cells + 1),
    ]
    grown = np.pad(valid, pad, mode="edge")
    w = blend_weight(grown, blend_cells)
    return w[pad[0][0] : pad[0][0] + rows, pad[1][0] : pad[1][0] + cols]
