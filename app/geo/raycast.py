"""Exact first-hit ray casting on the bilinear DEM surface, with earth curvature.

A ray leaves the camera (height h_C) with horizontal unit direction u and rises s metres
per horizontal metre. At horizontal distance D it stands at H(D) = h_C + s·D + c·D²
(c = (1 − k)/(2R), DESIGN.md §5). Along a short segment the ray's DEM (col, row) is linear
in D, so inside one bilinear cell the terrain T(D) is a quadratic in D, and so is
f(D) = T(D) − H(D): the first hit is the smallest root of f in the cell, solved in closed
form. Cells are visited in order with a 2-D DDA (Amanatides & Woo). A maximum-height
pyramid skips every segment whose lowest ray height clears the highest terrain under it.
The kernel is compiled with numba and runs rays in parallel.

A ray already at or under the terrain where it starts (at the minimum range) from a camera
that is itself under the DEM surface (a wrong height or position, or a coarse DEM on a
ridge) has no first hit: it gets its own status, `below_terrain`, a not-located reason like
`sky`. From a camera above the DEM such a ray hits at the minimum range, as before (terrain
within the minimum range, e.g. a ridge in front of a long minimum range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from app.geo.dem import DemGrid
from app.geo.local import (
    EARTH_RADIUS_M,
    REFRACTION_K,
    LocalFrame,
    curvature_coefficient,
    ground_scale,
)

LOCATED, SKY, OUT_OF_DEM, NO_DATA, BELOW_TERRAIN = 0, 1, 2, 3, 4
STATUS_NAMES = ("located", "sky", "out_of_dem", "no_data", "below_terrain")


@dataclass(frozen=True)
class Terrain:
    """A DEM prepared for casting: float64 heights and a max-height pyramid of cells."""

    heights: np.ndarray
    pyr: np.ndarray
    pyr_off: np.ndarray
    pyr_shape: np.ndarray
    hmax: float
    cell_m: float

    @staticmethod
    def from_grid(grid: DemGrid) -> Terrain:
        """Build the pyramid: level 0 is the max of each cell's 4 corners (no-data = +inf)."""
        h = np.ascontiguousarray(grid.heights, dtype=np.float64)
        hh = np.where(np.isfinite(h), h, np.inf)
        cell = np.maximum(
            np.maximum(hh[:-1, :-1], hh[:-1, 1:]), np.maximum(hh[1:, :-1], hh[1:, 1:])
        )
        levels = [cell]
        while max(levels[-1].shape) > 1:
            a = levels[-1]
            r, c = a.shape
            p = np.full((r + r % 2, c + c % 2), -np.inf)
            p[:r, :c] = a
            levels.append(
                np.maximum(
                    np.maximum(p[0::2, 0::2], p[0::2, 1::2]),
                    np.maximum(p[1::2, 0::2], p[1::2, 1::2]),
                )
            )
        off = np.cumsum([0] + [lv.size for lv in levels[:-1]]).astype(np.int64)
        shape = np.array([lv.shape for lv in levels], dtype=np.int64)
        flat = np.concatenate([lv.ravel() for lv in levels])
        finite = h[np.isfinite(h)]
        cell_m = float(min(abs(grid.transform.a), abs(grid.transform.e)))
        return Terrain(h, flat, off, shape, float(finite.max()), cell_m)


@numba.njit(cache=True, inline="always")
def _lookup(
    tc: np.ndarray, tr: np.ndarray, e0: float, n0: float, sp: float, e: float, n: float
) -> tuple[bool, float, float]:
    """Bilinear (col, row) from the frame table; False outside it."""
    x = (e - e0) / sp
    y = (n - n0) / sp
    i = int(math.floor(x))
    j = int(math.floor(y))
    if i < 0 or j < 0 or i >= tc.shape[0] - 1 or j >= tc.shape[1] - 1:
        return False, 0.0, 0.0
    fx = x - i
    fy = y - j
    c = (
        tc[i, j] * (1 - fx) * (1 - fy)
        + tc[i + 1, j] * fx * (1 - fy)
        + tc[i, j + 1] * (1 - fx) * fy
        + tc[i + 1, j + 1] * fx * fy
    )
    r = (
        tr[i, j] * (1 - fx) * (1 - fy)
        + tr[i + 1, j] * fx * (1 - fy)
        + tr[i, j + 1] * (1 - fx) * fy
        + tr[i + 1, j + 1] * fx * fy
    )
    return True, c, r


INV_R = 1.0 / EARTH_RADIUS_M


@numba.njit(cache=True, inline="always")
def _ray_lookup(
    tc: np.ndarray,
    tr: np.ndarray,
    e0: float,
    n0: float,
    sp: float,
    ue: float,
    un: float,
    d: float,
    hc: float,
    s: float,
    c: float,
) -> tuple[bool, float, float]:
    """(col, row) under the ray at tangent distance d: the ground point D·(1 − H/R) away."""
    g = d * (1.0 - (hc + s * d + c * d * d) * INV_R)
    return _lookup(tc, tr, e0, n0, sp, g * ue, g * un)


@numba.njit(cache=True, inline="always")
def _surface(h: np.ndarray, c: float, r: float) -> float:
    """Bilinear height at (col, row); NaN outside or next to no-data; inf marks outside."""
    rows, cols = h.shape
    if c < 0 or r < 0 or c > cols - 1 or r > rows - 1:
        return np.inf
    i = min(int(math.floor(c)), cols - 2)
    j = min(int(math.floor(r)), rows - 2)
    p, q = c - i, r - j
    return (
        h[j, i] * (1 - p) * (1 - q)
        + h[j, i + 1] * p * (1 - q)
        + h[j + 1, i] * (1 - p) * q
        + h[j + 1, i + 1] * p * q
    )


@numba.njit(cache=True)
def _height_at(
    h: np.ndarray,
    tc: np.ndarray,
    tr: np.ndarray,
    e0: float,
    n0: float,
    sp: float,
    e: float,
    n: float,
) -> float:
    """Bilinear terrain under the ground offset (e, n), as the caster sees it (NaN outside)."""
    ok, c, r = _lookup(tc, tr, e0, n0, sp, e, n)
    t = _surface(h, c, r) if ok else np.nan
    return t if np.isfinite(t) else np.nan


def surface_height(terrain: Terrain, frame: LocalFrame, e: float, n: float) -> float:
    """The casting surface's height under the local ground offset (e, n), NaN off the DEM
    or next to no-data: what a ray from a camera there meets first (fast, one point)."""
    return float(
        _height_at(
            terrain.heights,
            frame.tab_col,
            frame.tab_row,
            frame.e0,
            frame.n0,
            frame.spacing,
            float(e),
            float(n),
        )
    )


@numba.njit(cache=True, inline="always")
def _box_max(
    pyr: np.ndarray, off: np.ndarray, shp: np.ndarray, i0: int, i1: int, j0: int, j1: int
) -> float:
    """Highest terrain over cells [i0..i1] x [j0..j1] from the pyramid (<= 4 lookups)."""
    size = max(i1 - i0, j1 - j0) + 1
    lv = 0
    while (1 << lv) < size:
        lv += 1
    if lv >= shp.shape[0]:
        lv = shp.shape[0] - 1
    nr, nc = shp[lv, 0], shp[lv, 1]
    best = -np.inf
    for bj in range(j0 >> lv, (j1 >> lv) + 1):
        for bi in range(i0 >> lv, (i1 >> lv) + 1):
            if bj < nr and bi < nc:
                v = pyr[off[lv] + bj * nc + bi]
                if v > best:
                    best = v
    return best


@numba.njit(cache=True)
def _first_root(f0: float, f1: float, f2: float, length: float) -> float:
    """Smallest t in [0, length] with f0 + f1·t + f2·t² = 0 (f0 < 0), else -1."""
    if abs(f2) * length <= 1e-13 * (abs(f1) + 1e-300):
        if f1 > 0.0:
            t = -f0 / f1
            if t <= length:
                return max(t, 0.0)
        return -1.0
    disc = f1 * f1 - 4.0 * f2 * f0
    if disc < 0.0:
        return -1.0
    sq = math.sqrt(disc)
    q = -0.5 * (f1 + (sq if f1 >= 0 else -sq))
    best = -1.0
    for t in (q / f2, f0 / q if q != 0.0 else -1.0):
        if -1e-9 <= t <= length and (best < 0.0 or t < best):
            best = max(t, 0.0)
    return best


@numba.njit(cache=True)
def _cast_one(
    h: np.ndarray,
    pyr: np.ndarray,
    off: np.ndarray,
    shp: np.ndarray,
    hmax: float,
    tc: np.ndarray,
    tr: np.ndarray,
    e0: float,
    n0: float,
    sp: float,
    ue: float,
    un: float,
    s: float,
    hc: float,
    c: float,
    dmin: float,
    dmax: float,
    seg: float,
    out: np.ndarray,
) -> None:
    """Cast one ray; writes (status, D, height, col, row, f'(D)) into `out`; a ray at or
    under the terrain at its start (D = dmin) from a camera under the terrain at D = 0 is
    BELOW_TERRAIN, not a hit at dmin."""
    rows, cols = h.shape
    d = dmin
    out[0] = SKY
    while True:
        if d >= dmax:
            return
        if hc + s * d + c * d * d > hmax and s + 2.0 * c * d >= 0.0:
            return
        d1 = min(d + seg, dmax)
        ok0, c0, r0 = _ray_lookup(tc, tr, e0, n0, sp, ue, un, d, hc, s, c)
        if not ok0:
            out[0] = OUT_OF_DEM
            return
        ok1, c1, r1 = _ray_lookup(tc, tr, e0, n0, sp, ue, un, d1, hc, s, c)
        while not ok1 and d1 - d > 1.0:
            d1 = 0.5 * (d + d1)
            ok1, c1, r1 = _ray_lookup(tc, tr, e0, n0, sp, ue, un, d1, hc, s, c)
        if not ok1:
            out[0] = OUT_OF_DEM
            return
        # lowest ray height over the segment
        hmin = min(hc + s * d + c * d * d, hc + s * d1 + c * d1 * d1)
        dv = -s / (2.0 * c) if c > 0.0 else -1.0
        if d < dv < d1:
            hmin = min(hmin, hc + s * dv + c * dv * dv)
        i0 = int(math.floor(min(c0, c1)))
        i1 = int(math.floor(max(c0, c1)))
        j0 = int(math.floor(min(r0, r1)))
        j1 = int(math.floor(max(r0, r1)))
        inside = i0 >= 0 and j0 >= 0 and i1 <= cols - 2 and j1 <= rows - 2
        if inside and hmin > _box_max(pyr, off, shp, i0, i1, j0, j1):
            d = d1
            continue
        # fine walk through the cells of this segment
        length = d1 - d
        a = (c1 - c0) / length
        b = (r1 - r0) / length
        i = int(math.floor(c0))
        j = int(math.floor(r0))
        si = 1 if a > 0 else -1
        sj = 1 if b > 0 else -1
        tmi = d + ((i + 1 - c0) / a if a > 0 else (i - c0) / a) if a != 0.0 else np.inf
        tmj = d + ((j + 1 - r0) / b if b > 0 else (j - r0) / b) if b != 0.0 else np.inf
        tdi = 1.0 / abs(a) if a != 0.0 else np.inf
        tdj = 1.0 / abs(b) if b != 0.0 else np.inf
        dc = d
        while True:
            if i < 0 or j < 0 or i > cols - 2 or j > rows - 2:
                out[0] = OUT_OF_DEM
                out[1] = dc
                return
            dn = min(tmi, tmj, d1)
            h00 = h[j, i]
            h10 = h[j, i + 1]
            h01 = h[j + 1, i]
            h11 = h[j + 1, i + 1]
            if not (
                np.isfinite(h00) and np.isfinite(h10) and np.isfinite(h01) and np.isfinite(h11)
            ):
                out[0] = NO_DATA
                out[1] = dc
                return
            p = c0 + a * (dc - d) - i
            q = r0 + b * (dc - d) - j
            e1 = h10 - h00
            e2 = h01 - h00
            e3 = h00 - h10 - h01 + h11
            t0 = h00 + e1 * p + e2 * q + e3 * p * q
            t1 = e1 * a + e2 * b + e3 * (p * b + q * a)
            t2 = e3 * a * b
            f0 = t0 - (hc + s * dc + c * dc * dc)
            f1 = t1 - (s + 2.0 * c * dc)
            f2 = t2 - c
            if f0 >= 0.0 and dc == dmin and hc < _height_at(h, tc, tr, e0, n0, sp, 0.0, 0.0):
                # under the terrain where the ray starts, and so is the camera: inside the DEM
                out[0] = BELOW_TERRAIN
                out[1] = dc
                return
            t = 0.0 if f0 >= 0.0 else _first_root(f0, f1, f2, dn - dc)
            if t >= 0.0:
                dh = dc + t
                out[0] = LOCATED
                out[1] = dh
                out[2] = t0 + t1 * t + t2 * t * t
                out[3] = c0 + a * (dh - d)
                out[4] = r0 + b * (dh - d)
                out[5] = f1 + 2.0 * f2 * t
                return
            if dn >= d1:
                break
            if tmi < tmj:
                i += si
                tmi += tdi
            else:
                j += sj
                tmj += tdj
            dc = dn
        d = d1


@numba.njit(parallel=True, cache=True)
def _cast_many(
    h: np.ndarray,
    pyr: np.ndarray,
    off: np.ndarray,
    shp: np.ndarray,
    hmax: float,
    tc: np.ndarray,
    tr: np.ndarray,
    e0: float,
    n0: float,
    sp: float,
    ue: np.ndarray,
    un: np.ndarray,
    s: np.ndarray,
    hc: float,
    c: float,
    dmin: float,
    dmax: np.ndarray,
    seg: float,
    out: np.ndarray,
) -> None:
    """Cast every ray (rows of `out`)."""
    for k in numba.prange(ue.shape[0]):
        _cast_one(
            h,
            pyr,
            off,
            shp,
            hmax,
            tc,
            tr,
            e0,
            n0,
            sp,
            ue[k],
            un[k],
            s[k],
            hc,
            c,
            dmin,
            dmax[k],
            seg,
            out[k],
        )


@dataclass(frozen=True)
class CastResult:
    """Per ray: status code, tangent-plane distance D, ground height, DEM col/row, f'(D);
    `ground` is the hit's ground (geodesic) distance D·(1 − H/R)."""

    status: np.ndarray
    distance: np.ndarray
    height: np.ndarray
    col: np.ndarray
    row: np.ndarray
    slope_rel: np.ndarray
    horiz: np.ndarray  # (n, 2) horizontal unit direction (e, n)
    rise: np.ndarray  # s: metres up per horizontal metre
    ground: np.ndarray

    def ground_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """The hits' (e, n) ground offsets in the local frame (NaN where not located)."""
        return self.ground * self.horiz[:, 0], self.ground * self.horiz[:, 1]


# small batches (a detection batch, an overlay) run faster without the thread pool's start-up
PARALLEL_MIN = 2000
_cast_many_serial = numba.njit(cache=True)(_cast_many.py_func)


def cast_rays(
    terrain: Terrain,
    frame: LocalFrame,
    camera_h: float,
    dirs: np.ndarray,
    refraction_k: float = REFRACTION_K,
    min_range_m: float = 2.0,
    max_range_m: float | np.ndarray = 20_000.0,
) -> CastResult:
    """Cast ENU unit directions from the camera; max range is horizontal distance."""
    dirs = np.asarray(dirs, np.float64).reshape(-1, 3)
    hn = np.hypot(dirs[:, 0], dirs[:, 1])
    hn_safe = np.maximum(hn, 1e-9)
    ue, un = dirs[:, 0] / hn_safe, dirs[:, 1] / hn_safe
    ue = np.where(hn > 1e-9, ue, 1.0)
    un = np.where(hn > 1e-9, un, 0.0)
    s = dirs[:, 2] / hn_safe
    dmax = np.broadcast_to(np.asarray(max_range_m, np.float64), (len(dirs),)).copy()
    out = np.full((len(dirs), 6), np.nan)
    seg = float(min(frame.spacing / 2.0, 16.0 * terrain.cell_m))
    kernel = _cast_many if len(dirs) >= PARALLEL_MIN else _cast_many_serial
    kernel(
        terrain.heights,
        terrain.pyr,
        terrain.pyr_off,
        terrain.pyr_shape,
        terrain.hmax,
        frame.tab_col,
        frame.tab_row,
        frame.e0,
        frame.n0,
        frame.spacing,
        np.ascontiguousarray(ue),
        np.ascontiguousarray(un),
        np.ascontiguousarray(s),
        float(camera_h),
        curvature_coefficient(refraction_k),
        float(min_range_m),
        dmax,
        seg,
        out,
    )
    return CastResult(
        out[:, 0].astype(np.int8),
        out[:, 1],
        out[:, 2],
        out[:, 3],
        out[:, 4],
        out[:, 5],
        np.column_stack([ue, un]),
        s,
        np.where(out[:, 0] == LOCATED, out[:, 1] * ground_scale(out[:, 2]), np.nan),
    )
