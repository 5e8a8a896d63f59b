"""Which of many (multi)polygons contain each point, at a cost per point that does not grow
with their number or size (province scale: thousands of licences of 1000 vertices).

Two levels, both flat arrays for numba:

- a uniform grid over the areas' bounding boxes: each cell lists the areas whose box
  overlaps it, so a point looks only at the areas of its cell;
- per area, horizontal bands: each band lists the edges whose y-range overlaps it, so the
  crossing test of PNPoly (`app.geo.pnpoly`) visits the few edges of the point's band.

The edge rule and arithmetic are PNPoly's own (`(yi > y) != (yj > y)` and the same
crossing expression), so the answers are those of `pnpoly.contains` for each area.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from app.geo.pnpoly import Rings

CACHE_ENTRIES = 200_000  # smaller indexes stay in cache: no need to sort the points
BANDS_PER_EDGE = 1  # a point's band then holds little more than the edges it crosses


def _csr(keys: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (n + 1) and values grouped by key (stable)."""
    order = np.argsort(keys, kind="stable")
    counts = np.bincount(keys, minlength=n)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), values[order]


def _spans(lo: np.ndarray, hi: np.ndarray, origin: float, inv: float, n: int) -> np.ndarray:
    """Clamped (first, last) cell of each [lo, hi] interval (as the kernel computes it)."""
    a = np.clip(np.floor((lo - origin) * inv), 0, n - 1).astype(np.int64)
    b = np.clip(np.floor((hi - origin) * inv), 0, n - 1).astype(np.int64)
    return np.stack([a, b])


def _expand(first: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(item, cell) for every cell of every item's [first, last] range."""
    k = last - first + 1
    item = np.repeat(np.arange(len(first)), k)
    cell = first[item] + (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k))
    return item, cell


@dataclass(frozen=True)
class AreaIndex:
    """Many areas' rings, indexed by a grid of boxes and per-area edge bands."""

    n: int
    boxes: np.ndarray  # (n, 4) x0, y0, x1, y1
    edges: np.ndarray  # (m, 4) xi, yi, xj, yj: vertex i and the one before it
    band_y0: np.ndarray  # per area: first band's y, 1 / band height, band count, offset
    band_inv: np.ndarray
    band_n: np.ndarray
    band_off: np.ndarray
    band_ptr: np.ndarray  # CSR over every area's bands: edge ids
    band_edges: np.ndarray
    grid: tuple[float, float, float, float, int, int]  # x0, y0, 1/cell w, 1/cell h, nx, ny
    cell_ptr: np.ndarray
    cell_areas: np.ndarray

    @staticmethod
    def of(areas: list[Rings]) -> AreaIndex:
        """Build the index (about a microsecond per edge)."""
        boxes = np.array([a.bbox for a in areas], float).reshape(-1, 4)
        edges, owner = [], []
        for k, a in enumerate(areas):
            for r in range(len(a.starts) - 1):
                s, e = a.starts[r], a.starts[r + 1]
                xs, ys = a.xs[s:e], a.ys[s:e]
                edges.append(np.column_stack([xs, ys, np.roll(xs, 1), np.roll(ys, 1)]))
                owner.append(np.full(e - s, k))
        ed = np.concatenate(edges) if edges else np.zeros((0, 4))
        own = np.concatenate(owner).astype(np.int64) if owner else np.zeros(0, np.int64)
        per = np.bincount(own, minlength=len(areas))
        band_n = np.maximum(1, BANDS_PER_EDGE * per).astype(np.int64)
        h = np.maximum(boxes[:, 3] - boxes[:, 1], 1e-300) if len(areas) else np.zeros(0)
        inv = band_n / h
        band_off = np.concatenate([[0], np.cumsum(band_n)[:-1]]).astype(np.int64)
        lo, hi = np.minimum(ed[:, 1], ed[:, 3]), np.maximum(ed[:, 1], ed[:, 3])
        first = np.clip(np.floor((lo - boxes[own, 1]) * inv[own]), 0, band_n[own] - 1)
        last = np.clip(np.floor((hi - boxes[own, 1]) * inv[own]), 0, band_n[own] - 1)
        item, band = _expand(first.astype(np.int64), last.astype(np.int64))
        ptr, bedges = _csr(band_off[own[item]] + band, item, int(band_n.sum()))
        # the grid: about as many cells as areas, square-ish in the data's aspect
        if len(areas):
            gx0, gy0 = boxes[:, 0].min(), boxes[:, 1].min()
            w = max(boxes[:, 2].max() - gx0, 1e-12)
            hh = max(boxes[:, 3].max() - gy0, 1e-12)
        else:
            gx0 = gy0 = 0.0
            w = hh = 1.0
        cells = max(1, min(4 * len(areas), 1 << 20))
        nx = max(1, int(round(np.sqrt(cells * w / hh))))
        ny = max(1, int(round(cells / nx)))
        ix, iy = nx / w, ny / hh
        sx = _spans(boxes[:, 0], boxes[:, 2], gx0, ix, nx)
        sy = _spans(boxes[:, 1], boxes[:, 3], gy0, iy, ny)
        ax, cx = _expand(sx[0], sx[1])
        ay, cy = _expand(sy[0], sy[1])
        # every (area, x cell) with every (area, y cell) of the same area
        pairs_a, pairs_c = [], []
        for k in range(len(areas)):
            xs_k, ys_k = cx[ax == k], cy[ay == k]
            pairs_a.append(np.full(len(xs_k) * len(ys_k), k))
            pairs_c.append((ys_k[:, None] * nx + xs_k[None, :]).ravel())
        pa = np.concatenate(pairs_a).astype(np.int64) if pairs_a else np.zeros(0, np.int64)
        pc = np.concatenate(pairs_c).astype(np.int64) if pairs_c else np.zeros(0, np.int64)
        cptr, careas = _csr(pc, pa, nx * ny)
        return AreaIndex(
            len(areas),
            boxes,
            np.ascontiguousarray(ed),
            np.ascontiguousarray(boxes[:, 1]),
            inv,
            band_n,
            band_off,
            ptr,
            bedges.astype(np.int64),
            (float(gx0), float(gy0), float(ix), float(iy), nx, ny),
            cptr,
            careas.astype(np.int64),
        )

    def _args(self) -> tuple[Any, ...]:
        """The arrays the kernels take."""
        return (
            self.boxes,
            self.edges,
            self.band_y0,
            self.band_inv,
            self.band_n,
            self.band_off,
            self.band_ptr,
            self.band_edges,
            *self.grid,
            self.cell_ptr,
            self.cell_areas,
        )

    def containing(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point index, area index) of every point inside an area, sorted by point then
        area."""
        x = np.ascontiguousarray(x, np.float64)
        y = np.ascontiguousarray(y, np.float64)
        args = self._args()
        owner, count = _first(x, y, *args)
        pts = np.flatnonzero(count)
        ids = owner[pts]
        many = np.flatnonzero(count > 1)  # overlapping licences: rare, listed in full
        if len(many):
            offs = np.concatenate([[0], np.cumsum(count[many])]).astype(np.int64)
            mp, mi = _fill(x[many], y[many], offs, *args)
            keep = np.isin(pts, many, invert=True)
            pts = np.concatenate([pts[keep], many[mp]])
            ids = np.concatenate([ids[keep], mi])
            order = np.lexsort((ids, pts))
            pts, ids = pts[order], ids[order]
        return pts, ids

    def owner(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The lowest index of an area containing each point, or -1."""
        x = np.ascontiguousarray(x, np.float64)
        y = np.ascontiguousarray(y, np.float64)
        return _first(x, y, *self._args())[0]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _inside(k, x, y, boxes, edges, by0, binv, bn, boff, bptr, bedges):  # type: ignore[no-untyped-def]
    """PNPoly of one point against area k, over the edges of its band."""
    if not (boxes[k, 0] <= x <= boxes[k, 2] and boxes[k, 1] <= y <= boxes[k, 3]):
        return False
    b = int(np.floor((y - by0[k]) * binv[k]))
    b = min(max(b, 0), bn[k] - 1) + boff[k]
    c = False
    for q in range(bptr[b], bptr[b + 1]):
        e = bedges[q]
        xi, yi, xj, yj = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
        # branch-free; where yi == yj the division is inf or nan, masked by the first term
        c ^= ((yi > y) != (yj > y)) & (x < (xj - xi) * (y - yi) / (yj - yi) + xi)
    return c


@numba.njit(cache=True, inline="always")
def _cell(x, y, gx0, gy0, ix, iy, nx, ny):  # type: ignore[no-untyped-def]
    """The grid cell of a point (clamped as the areas' spans were), or -1 left of or
    below the grid (a point beyond its far sides lands in a last cell and fails the
    boxes there)."""
    if not (x >= gx0 and y >= gy0):  # also NaN
        return -1
    cx = min(int(np.floor((x - gx0) * ix)), nx - 1)
    cy = min(int(np.floor((y - gy0) * iy)), ny - 1)
    return cy * nx + cx


@numba.njit(cache=True, error_model="numpy")
def _first(
    x, y, boxes, edges, by0, binv, bn, boff, bptr, bedges, gx0, gy0, ix, iy, nx, ny, cptr, careas
):  # type: ignore[no-untyped-def]
    """The lowest containing area of each point (-1 for none) and how many contain it.
    A large index is visited cell by cell (a counting sort of the points), so an area's
    edges stay in cache."""
    n = len(x)
    owner = np.full(n, -1, np.int64)
    count = np.zeros(n, np.int64)
    cell = np.empty(n, np.int64)
    start = np.zeros(nx * ny + 1, np.int64)
    for p in range(n):
        c = _cell(x[p], y[p], gx0, gy0, ix, iy, nx, ny)
        cell[p] = c
        if c >= 0 and cptr[c + 1] > cptr[c]:
            start[c + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    if len(bedges) < CACHE_ENTRIES:  # it all stays in cache: visit the points in order
        order = np.arange(n)
    else:
        order = np.empty(start[-1], np.int64)
        fill = start[:-1].copy()
        for p in range(n):
            c = cell[p]
            if c >= 0 and cptr[c + 1] > cptr[c]:
                order[fill[c]] = p
                fill[c] += 1
    for o in range(len(order)):
        p = order[o]
        c = cell[p]
        if c < 0:
            continue
        for q in range(cptr[c], cptr[c + 1]):
            k = careas[q]
            if _inside(k, x[p], y[p], boxes, edges, by0, binv, bn, boff, bptr, bedges):
                if count[p] == 0:
                    owner[p] = k
                count[p] += 1
    return owner, count


@numba.njit(cache=True, error_model="numpy")
def _fill(
    x,
    y,
    offs,
    boxes,
    edges,
    by0,
    binv,
    bn,
    boff,
    bptr,
    bedges,
    gx0,
    gy0,
    ix,
    iy,
    nx,
    ny,
    cptr,
    careas,
):  # type: ignore[no-untyped-def]
    """The (point, area) pairs, areas ascending per point."""
    pts = np.empty(offs[-1], np.int64)
    ids = np.empty(offs[-1], np.int64)
    for p in range(len(x)):
        c = _cell(x[p], y[p], gx0, gy0, ix, iy, nx, ny)
        if c < 0:
            continue
        w = offs[p]
        for q in range(cptr[c], cptr[c + 1]):
            k = careas[q]
            if _inside(k, x[p], y[p], boxes, edges, by0, binv, bn, boff, bptr, bedges):
                pts[w] = p
                ids[w] = k
                w += 1
    return pts, ids
