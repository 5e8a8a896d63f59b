"""Independent geodetic reference for the ray caster: straight rays marched in ECEF.

Shares no code with `app`: numpy, pyproj and affine only. Conventions (the "same physics"
as DESIGN.md §5 with refraction k = 0):

- ENU is the local geodetic east-north-up frame at the camera's (lat, lon) on WGS84; up
  is the ellipsoid normal (geodetic, not geocentric, latitude).
- DEM heights and the camera height are in the DEM's vertical datum; the offset to
  ellipsoidal heights is taken as constant over the scene and set to zero, so the camera
  sits at ellipsoidal height h_cam and a ray point's ellipsoidal height is compared
  directly with the DEM height under it.
- A ray is a straight line in ECEF (EPSG:4978), so earth curvature is exact and there is
  no refraction. Ray points go ECEF -> WGS84 (EPSG:4979, lon/lat/h) -> DEM CRS through a
  direct pyproj transformer from EPSG:4326 (2-D, always_xy) -> bilinear DEM height.
- Minimum and maximum range are horizontal distances: the minimum along the ENU tangent
  plane, the maximum as the WGS84 geodesic distance from the camera to the point's nadir.
- Status: `located`; `sky` (passes max range, or climbs above the highest DEM cell while
  rising, so it can never come down again); `out_of_dem` (reaches a point outside the
  DEM's cell-centre extent or next to a no-data cell before any hit; `no_data` tells the
  second case apart).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyproj
from affine import Affine

WGS84_A = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
GEOD = pyproj.Geod(ellps="WGS84")
BISECTIONS = 20
# the march goes in chunks: at most this many samples over all active rays, and at most
# CHUNK_M metres of ray each (rays stop at their first event, so short chunks waste little)
CHUNK_POINTS = 1_500_000
CHUNK_M = 1500.0

_ECEF_TO_GEO = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
_GEO_TO_ECEF = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def bilinear(heights: np.ndarray, transform: Affine, x: Any, y: Any) -> np.ndarray:
    """Bilinear height at DEM-CRS (x, y); cell centres at pixel (col+0.5, row+0.5)."""
    h = np.asarray(heights, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    rows, cols = h.shape
    inv = ~transform
    # fractional array indices: integers are cell centres
    ci = inv.a * x + inv.b * y + inv.c - 0.5
    rj = inv.d * x + inv.e * y + inv.f - 0.5
    inside = (ci >= 0.0) & (ci <= cols - 1) & (rj >= 0.0) & (rj <= rows - 1)
    inside &= np.isfinite(ci) & np.isfinite(rj)
    ci = np.where(inside, ci, 0.0)
    rj = np.where(inside, rj, 0.0)
    i0 = np.clip(np.floor(ci).astype(np.int64), 0, max(cols - 2, 0))
    j0 = np.clip(np.floor(rj).astype(np.int64), 0, max(rows - 2, 0))
    i1 = np.minimum(i0 + 1, cols - 1)
    j1 = np.minimum(j0 + 1, rows - 1)
    p = ci - i0
    q = rj - j0
    h00, h10 = h[j0, i0], h[j0, i1]
    h01, h11 = h[j1, i0], h[j1, i1]
    out = (h00 * (1 - p) + h10 * p) * (1 - q) + (h01 * (1 - p) + h11 * p) * q
    ok = inside & np.isfinite(h00) & np.isfinite(h10) & np.isfinite(h01) & np.isfinite(h11)
    return np.where(ok, out, np.nan)


def inside_extent(heights: np.ndarray, transform: Affine, x: Any, y: Any) -> np.ndarray:
    """True where (x, y) lies inside the DEM's cell-centre extent (no-data or not)."""
    rows, cols = np.shape(heights)
    inv = ~transform
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ci = inv.a * x + inv.b * y + inv.c - 0.5
    rj = inv.d * x + inv.e * y + inv.f - 0.5
    return (ci >= 0.0) & (ci <= cols - 1) & (rj >= 0.0) & (rj <= rows - 1)


def enu_basis(lat: float, lon: float) -> np.ndarray:
    """Rows east, north, up (geodetic normal) in ECEF at (lat, lon) degrees."""
    la, lo = math.radians(lat), math.radians(lon)
    sl, cl = math.sin(la), math.cos(la)
    so, co = math.sin(lo), math.cos(lo)
    return np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )


def enu_to_ecef_dirs(lat: float, lon: float, dirs_enu: Any) -> np.ndarray:
    """Rotate (n, 3) ENU directions at (lat, lon) degrees into ECEF directions."""
    d = np.asarray(dirs_enu, dtype=np.float64).reshape(-1, 3)
    return d @ enu_basis(lat, lon)


def geodetic_to_ecef(lon: Any, lat: Any, h: Any) -> np.ndarray:
    """WGS84 lon/lat degrees and ellipsoidal height to (n, 3) ECEF via pyproj."""
    x, y, z = _GEO_TO_ECEF.transform(
        np.atleast_1d(np.asarray(lon, np.float64)),
        np.atleast_1d(np.asarray(lat, np.float64)),
        np.atleast_1d(np.asarray(h, np.float64)),
    )
    return np.column_stack([x, y, z])


def ecef_to_geodetic(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., 3) ECEF to WGS84 (lon, lat, ellipsoidal h) via pyproj EPSG:4978 -> 4979."""
    lon, lat, h = _ECEF_TO_GEO.transform(p[..., 0], p[..., 1], p[..., 2])
    return np.asarray(lon), np.asarray(lat), np.asarray(h)


def radius_of_curvature(lat: float, azimuth_deg: float) -> float:
    """Radius of the WGS84 normal section at lat (deg) in azimuth (deg from north)."""
    s2 = math.sin(math.radians(lat)) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    m = WGS84_A * (1.0 - WGS84_E2) / w**3
    n = WGS84_A / w
    a = math.radians(azimuth_deg)
    return 1.0 / (math.cos(a) ** 2 / m + math.sin(a) ** 2 / n)


def dem_transformer(dem_crs: Any) -> pyproj.Transformer:
    """The direct WGS84 lon/lat -> DEM CRS transformer (2-D, always_xy)."""
    return pyproj.Transformer.from_crs(
        "EPSG:4326", pyproj.CRS.from_user_input(dem_crs), always_xy=True
    )


class _Sampler:
    """Evaluates ECEF ray points: geodetic position, DEM x/y, terrain and the gap."""

    def __init__(
        self,
        heights: np.ndarray,
        transform: Affine,
        to_dem: pyproj.Transformer,
        with_height: bool,
    ) -> None:
        """Keep the DEM and the transformer."""
        self.heights = np.asarray(heights, dtype=np.float64)
        self.transform = transform
        self.to_dem = to_dem
        self.with_height = with_height

    def __call__(self, p: np.ndarray) -> dict[str, np.ndarray]:
        """Sample (..., 3) ECEF points."""
        lon, lat, h = ecef_to_geodetic(p)
        if self.with_height:
            x, y, _ = self.to_dem.transform(lon, lat, h)
        else:
            x, y = self.to_dem.transform(lon, lat)
        x, y = np.asarray(x), np.asarray(y)
        terrain = bilinear(self.heights, self.transform, x, y)
        return {
            "lon": lon,
            "lat": lat,
            "h": h,
            "x": x,
            "y": y,
            "terrain": terrain,
            "gap": h - terrain,
        }


def ecef_ray_hits(
    heights: np.ndarray,
    transform: Affine,
    dem_crs: Any,
    lat: float,
    lon: float,
    h_cam: float,
    dirs_enu: Any,
    max_range_m: float = 20_000.0,
    step_m: float | None = None,
    min_range_m: float = 2.0,
    to_dem: pyproj.Transformer | None = None,
    to_dem_with_height: bool = False,
) -> dict[str, np.ndarray]:
    """First terrain hit of each straight ECEF ray from the camera (see module docstring)."""
    # `to_dem` ((lon, lat) degrees -> DEM (x, y)) overrides the transformer built from
    # `dem_crs`; `to_dem_with_height` also hands it the point's ellipsoidal height (PROJ's
    # 2-D path takes h = 0; a 3-D Helmert then moves x/y by ~2.5 cm per km for CH1903).
    # Returns per ray: status, lat, lon, height (terrain), x, y, ground_distance_m, plus
    # range_m (along the ray), h_ellps (the ray point's), no_data, exit_distance_m.
    heights = np.asarray(heights, dtype=np.float64)
    dirs = np.asarray(dirs_enu, dtype=np.float64).reshape(-1, 3)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    n = len(dirs)
    tr = to_dem if to_dem is not None else dem_transformer(dem_crs)
    sample = _Sampler(heights, transform, tr, to_dem_with_height)
    # pixel sizes (|a|, |e| for a north-up grid; the norms also hold when rotated)
    cell = min(math.hypot(transform.a, transform.d), math.hypot(transform.b, transform.e))
    step = float(step_m) if step_m is not None else cell / 8.0
    finite = heights[np.isfinite(heights)]
    hmax = float(finite.max()) if finite.size else -np.inf
    hmin = float(finite.min()) if finite.size else 0.0

    cam = geodetic_to_ecef(lon, lat, h_cam)[0]
    d_ecef = enu_to_ecef_dirs(lat, lon, dirs)
    hn = np.hypot(dirs[:, 0], dirs[:, 1])
    t_start = np.where(hn > 1e-9, min_range_m / np.maximum(hn, 1e-9), min_range_m)
    t_cap = 2.2 * max_range_m + 2.0 * (abs(h_cam) + abs(hmax) + abs(hmin)) + 1000.0

    status = np.full(n, "sky", dtype=object)
    no_data = np.zeros(n, dtype=bool)
    exit_dist = np.full(n, np.nan)
    lo_t = np.full(n, np.nan)  # last sample above the terrain
    hi_t = np.full(n, np.nan)  # first sample at or below it
    first_hit = np.zeros(n, dtype=bool)  # already at or below the terrain at min range
    active = np.ones(n, dtype=bool)
    k0 = np.zeros(n, dtype=np.int64)  # index of the next sample per ray
    prev_t = np.full(n, np.nan)

    while active.any():
        idx = np.flatnonzero(active)
        m = max(16, min(CHUNK_POINTS // len(idx), math.ceil(CHUNK_M / step)))
        ks = k0[idx, None] + np.arange(m)[None, :]
        t = t_start[idx, None] + step * ks
        p = cam + t[..., None] * d_ecef[idx, None, :]
        s = sample(p)
        gap, h = s["gap"], s["h"]
        # max range: horizontal geodesic distance grows along the ray, so only a ray whose
        # chunk ends beyond max range needs the distance of every sample
        end = GEOD.inv(
            np.full(len(idx), lon), np.full(len(idx), lat), s["lon"][:, -1], s["lat"][:, -1]
        )[2]
        beyond = np.zeros_like(gap, dtype=bool)
        far = np.flatnonzero(end > max_range_m)
        if far.size:
            dist = GEOD.inv(
                np.full((far.size, m), lon),
                np.full((far.size, m), lat),
                s["lon"][far],
                s["lat"][far],
            )[2]
            beyond[far] = dist > max_range_m
        # rising above every DEM cell: never comes down again (height is convex along a line)
        up = _up_vectors(s["lat"], s["lon"])
        rising = np.einsum("rkc,rc->rk", up, d_ecef[idx]) >= 0.0
        escaped = (h > hmax) & rising
        hit = np.isfinite(gap) & (gap <= 0.0)
        nan = ~np.isfinite(gap)
        over = (t > t_cap) | beyond
        event = escaped | hit | nan | over
        any_ev = event.any(axis=1)
        first = np.argmax(event, axis=1)
        rows = np.arange(len(idx))
        for r in np.flatnonzero(any_ev):
            i, k = idx[r], first[r]
            if escaped[r, k] or (over[r, k] and not hit[r, k]):
                status[i] = "sky"
            elif hit[r, k]:
                status[i] = "located"
                hi_t[i] = t[r, k]
                if k > 0:
                    lo_t[i] = t[r, k - 1]
                elif np.isfinite(prev_t[i]):
                    lo_t[i] = prev_t[i]
                else:
                    first_hit[i] = True
            else:
                status[i] = "out_of_dem"
                no_data[i] = bool(inside_extent(heights, transform, s["x"][r, k], s["y"][r, k]))
                exit_dist[i] = GEOD.inv(lon, lat, s["lon"][r, k], s["lat"][r, k])[2]
            active[i] = False
        still = idx[~any_ev]
        prev_t[still] = t[rows[~any_ev], -1]
        k0[still] += m

    return _refine(
        sample,
        cam,
        d_ecef,
        status,
        lo_t,
        hi_t,
        first_hit,
        lat,
        lon,
        max_range_m,
        no_data,
        exit_dist,
    )


def _up_vectors(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Ellipsoid normals (..., 3) in ECEF at geodetic lat/lon degrees."""
    la, lo = np.radians(lat), np.radians(lon)
    cl = np.cos(la)
    return np.stack([cl * np.cos(lo), cl * np.sin(lo), np.sin(la)], axis=-1)


def _refine(
    sample: _Sampler,
    cam: np.ndarray,
    d_ecef: np.ndarray,
    status: np.ndarray,
    lo_t: np.ndarray,
    hi_t: np.ndarray,
    first_hit: np.ndarray,
    lat: float,
    lon: float,
    max_range_m: float,
    no_data: np.ndarray,
    exit_dist: np.ndarray,
) -> dict[str, np.ndarray]:
    """Bisect each located ray's bracketing step and fill the per-ray result arrays."""
    n = len(status)
    out = {
        k: np.full(n, np.nan)
        for k in ("lat", "lon", "height", "x", "y", "ground_distance_m", "range_m", "h_ellps")
    }
    loc = np.flatnonzero(status == "located")
    if loc.size:
        lo, hi = lo_t[loc].copy(), hi_t[loc].copy()
        br = ~first_hit[loc]
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            g = sample(cam + mid[:, None] * d_ecef[loc])["gap"]
            # a no-data point inside the bracket counts as the first event (becomes hi)
            down = ~(g > 0.0)
            hi = np.where(br & down, mid, hi)
            lo = np.where(br & ~down, mid, lo)
        s = sample(cam + hi[:, None] * d_ecef[loc])
        bad = ~np.isfinite(s["terrain"])
        dist = GEOD.inv(np.full(loc.size, lon), np.full(loc.size, lat), s["lon"], s["lat"])[2]
        out["lat"][loc], out["lon"][loc] = s["lat"], s["lon"]
        out["height"][loc] = s["terrain"]
        out["h_ellps"][loc] = s["h"]
        out["x"][loc], out["y"][loc] = s["x"], s["y"]
        out["ground_distance_m"][loc] = dist
        out["range_m"][loc] = hi
        gone = loc[bad]
        status[gone] = "out_of_dem"
        no_data[gone] = inside_extent(sample.heights, sample.transform, s["x"][bad], s["y"][bad])
        exit_dist[gone] = dist[bad]
        status[loc[~bad & (dist > max_range_m)]] = "sky"
        for k in out:
            out[k][status != "located"] = np.nan
    out["status"] = status.astype(str)
    out["no_data"] = no_data
    out["exit_distance_m"] = exit_dist
    return out
