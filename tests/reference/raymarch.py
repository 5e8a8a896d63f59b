"""Reference ray marchers on the same bilinear surface, for tests and benchmarks.

`march_numpy` is the plain baseline: fixed steps of half a cell with bisection, vectorised
over rays with numpy. `march_reference` takes very fine steps (compiled) and bisects; it is
slow but independent of the DDA/quadratic logic of `raycast`. Both give BELOW_TERRAIN to
a ray at or under the terrain at the minimum range from a camera under the terrain, as
`raycast` does.
"""

from __future__ import annotations

import numba
import numpy as np

from app.geo.local import EARTH_RADIUS_M, REFRACTION_K, LocalFrame, curvature_coefficient
from app.geo.raycast import (
    BELOW_TERRAIN,
    LOCATED,
    NO_DATA,
    OUT_OF_DEM,
    SKY,
    Terrain,
    _height_at,
    _ray_lookup,
    _surface,
)


@numba.njit(parallel=True, cache=True)
def _reference(
    h: np.ndarray,
    tc: np.ndarray,
    tr: np.ndarray,
    e0: float,
    n0: float,
    sp: float,
    ue: np.ndarray,
    un: np.ndarray,
    s: np.ndarray,
    hc: float,
    cc: float,
    dmin: float,
    dmax: float,
    step: float,
    out: np.ndarray,
) -> None:
    """Fine fixed-step march with 60 bisections at the first sign change."""
    for k in numba.prange(ue.shape[0]):
        out[k, 0] = SKY
        dprev = dmin
        d = dmin
        while d <= dmax:
            ok, c, r = _ray_lookup(tc, tr, e0, n0, sp, ue[k], un[k], d, hc, s[k], cc)
            t = _surface(h, c, r) if ok else np.inf
            if t == np.inf:
                out[k, 0] = OUT_OF_DEM
                break
            if not np.isfinite(t):
                out[k, 0] = NO_DATA
                break
            f = t - (hc + s[k] * d + cc * d * d)
            if f >= 0 and d == dmin and hc < _height_at(h, tc, tr, e0, n0, sp, 0.0, 0.0):
                out[k, 0] = BELOW_TERRAIN  # starts inside the terrain, as the camera: no hit
                out[k, 1] = d
                break
            if f >= 0:
                lo, hi = dprev, d
                if d > dmin:
                    for _ in range(60):
                        mid = 0.5 * (lo + hi)
                        ok, c, r = _ray_lookup(tc, tr, e0, n0, sp, ue[k], un[k], mid, hc, s[k], cc)
                        fm = _surface(h, c, r) - (hc + s[k] * mid + cc * mid * mid)
                        if fm >= 0:
                            hi = mid
                        else:
                            lo = mid
                out[k, 0] = LOCATED
                out[k, 1] = hi
                break
            dprev = d
            d += step


def _split(dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal unit direction and rise per horizontal metre."""
    hn = np.maximum(np.hypot(dirs[:, 0], dirs[:, 1]), 1e-9)
    return dirs[:, 0] / hn, dirs[:, 1] / hn, dirs[:, 2] / hn


def march_reference(
    terrain: Terrain,
    frame: LocalFrame,
    camera_h: float,
    dirs: np.ndarray,
    k: float = REFRACTION_K,
    min_range: float = 2.0,
    max_range: float = 20_000.0,
    step_cells: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """(status, D) of each ray by a fine march (step_cells of a cell per step)."""
    ue, un, s = _split(np.asarray(dirs, float))
    out = np.full((len(ue), 2), np.nan)
    _reference(
        terrain.heights,
        frame.tab_col,
        frame.tab_row,
        frame.e0,
        frame.n0,
        frame.spacing,
        ue,
        un,
        s,
        camera_h,
        curvature_coefficient(k),
        min_range,
        max_range,
        step_cells * terrain.cell_m,
        out,
    )
    return out[:, 0].astype(np.int8), out[:, 1]


def march_numpy(
    terrain: Terrain,
    frame: LocalFrame,
    camera_h: float,
    dirs: np.ndarray,
    k: float = REFRACTION_K,
    min_range: float = 2.0,
    max_range: float = 20_000.0,
    bisections: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """(status, D) by half-cell steps and bisection, vectorised over rays with numpy."""
    ue, un, s = _split(np.asarray(dirs, float))
    n = len(ue)
    cc = curvature_coefficient(k)
    step = 0.5 * terrain.cell_m
    status = np.full(n, SKY, np.int8)
    dist = np.full(n, np.nan)
    active = np.arange(n)
    d_prev = np.full(n, min_range)
    d = min_range
    h = terrain.heights

    def surface(idx: np.ndarray, dd: np.ndarray) -> np.ndarray:
        g = dd * (1.0 - (camera_h + s[idx] * dd + cc * dd * dd) / EARTH_RADIUS_M)
        e, nn = g * ue[idx], g * un[idx]
        x, y = (e - frame.e0) / frame.spacing, (nn - frame.n0) / frame.spacing
        i, j = np.floor(x).astype(int), np.floor(y).astype(int)
        inside = (
            (i >= 0)
            & (j >= 0)
            & (i < frame.tab_col.shape[0] - 1)
            & (j < frame.tab_col.shape[1] - 1)
        )
        i, j = np.clip(i, 0, frame.tab_col.shape[0] - 2), np.clip(j, 0, frame.tab_col.shape[1] - 2)
        fx, fy = x - i, y - j
        tc, tr = frame.tab_col, frame.tab_row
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
        rows, cols = h.shape
        inside &= (c >= 0) & (r >= 0) & (c <= cols - 1) & (r <= rows - 1)
        ci = np.clip(np.floor(c).astype(int), 0, cols - 2)
        rj = np.clip(np.floor(r).astype(int), 0, rows - 2)
        p, q = np.clip(c - ci, 0, 1), np.clip(r - rj, 0, 1)
        t = (
            h[rj, ci] * (1 - p) * (1 - q)
            + h[rj, ci + 1] * p * (1 - q)
            + h[rj + 1, ci] * (1 - p) * q
            + h[rj + 1, ci + 1] * p * q
        )
        return np.where(inside, t, np.inf)

    under = float(
        _height_at(h, frame.tab_col, frame.tab_row, frame.e0, frame.n0, frame.spacing, 0.0, 0.0)
    )
    while active.size and d <= max_range:
        dd = np.full(active.size, d)
        t = surface(active, dd)
        f = t - (camera_h + s[active] * dd + cc * dd * dd)
        out = np.isinf(t)
        nod = np.isnan(t)
        hit = ~out & ~nod & (f >= 0)
        status[active[out]] = OUT_OF_DEM
        status[active[nod]] = NO_DATA
        # starts inside the terrain, as the camera does: no first hit
        below = hit & (d == min_range) & (camera_h < under)
        status[active[below]], dist[active[below]] = BELOW_TERRAIN, d
        hit &= ~below
        if hit.any():
            idx = active[hit]
            lo, hi = d_prev[idx].copy(), dd[hit].copy()
            for _ in range(bisections):
                mid = 0.5 * (lo + hi)
                fm = surface(idx, mid) - (camera_h + s[idx] * mid + cc * mid * mid)
                above = fm >= 0
                hi = np.where(above, mid, hi)
                lo = np.where(above, lo, mid)
            status[idx], dist[idx] = LOCATED, hi
        keep = ~(out | nod | hit | below)
        active = active[keep]
        d_prev[active] = d
        d += step
    return status, dist


@numba.njit(cache=True)
def _gap(
    h: np.ndarray,
    tc: np.ndarray,
    tr: np.ndarray,
    e0: float,
    n0: float,
    sp: float,
    ue: np.ndarray,
    un: np.ndarray,
    s: np.ndarray,
    hc: float,
    cc: float,
    d: np.ndarray,
    out: np.ndarray,
) -> None:
    """Terrain minus ray height at distance d of each ray."""
    for k in range(ue.shape[0]):
        ok, c, r = _ray_lookup(tc, tr, e0, n0, sp, ue[k], un[k], d[k], hc, s[k], cc)
        out[k] = (_surface(h, c, r) if ok else np.nan) - (hc + s[k] * d[k] + cc * d[k] * d[k])


def surface_gap(
    terrain: Terrain,
    frame: LocalFrame,
    camera_h: float,
    dirs: np.ndarray,
    distance: np.ndarray,
    k: float = REFRACTION_K,
) -> np.ndarray:
    """Terrain minus ray height at a horizontal distance along each ray (0 on the surface)."""
    ue, un, s = _split(np.asarray(dirs, float))
    out = np.full(len(ue), np.nan)
    _gap(
        terrain.heights,
        frame.tab_col,
        frame.tab_row,
        frame.e0,
        frame.n0,
        frame.spacing,
        ue,
        un,
        s,
        camera_h,
        curvature_coefficient(k),
        np.asarray(distance, float),
        out,
    )
    return out
