"""Pixel <-> ground for one camera at one PTZ state: locate, project, uncertainty."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.geo.camera import CameraModel
from app.geo.dem import DemGrid
from app.geo.errors import GeoError
from app.geo.local import REFRACTION_K, LocalFrame, curvature_coefficient, ground_scale
from app.geo.raycast import BELOW_TERRAIN, LOCATED, STATUS_NAMES, CastResult, Terrain, cast_rays


@dataclass(frozen=True)
class Sigmas:
    """1-sigma error sources: pixel noise, calibration (angle), DEM height."""

    pixel_px: float = 1.0
    calibration_deg: float = 0.05
    dem_m: float = 5.0


@dataclass(frozen=True)
class Site:
    """What does not change with PTZ: terrain, local frame, camera height, refraction."""

    terrain: Terrain
    frame: LocalFrame
    camera_h: float
    refraction_k: float = REFRACTION_K
    min_range_m: float = 2.0
    max_range_m: float = 20_000.0
    grazing_deg: float = 2.5
    # per-cell vertical 1-sigma (m) on frame.grid's grid (a terrain stack's), None: Sigmas'
    height_sigma: DemGrid | None = field(default=None, compare=False)

    def cast(self, dirs: np.ndarray, max_range_m: float | np.ndarray | None = None) -> CastResult:
        """Cast ENU unit directions from this camera (max range defaults to the site's)."""
        rng = self.max_range_m if max_range_m is None else max_range_m
        return cast_rays(
            self.terrain, self.frame, self.camera_h, dirs, self.refraction_k, self.min_range_m, rng
        )


@dataclass(frozen=True)
class Located:
    """Per-pixel results of `locate` (arrays; NaN where not located)."""

    status: list[str]
    lon: np.ndarray
    lat: np.ndarray
    height: np.ndarray
    range_m: np.ndarray
    distance_m: np.ndarray
    incidence_deg: np.ndarray
    grazing: np.ndarray
    east: np.ndarray
    north: np.ndarray
    ellipse: np.ndarray  # (n, 3): semi_major_m, semi_minor_m, azimuth_deg
    cov: np.ndarray  # (n, 2, 2) east/north covariance, m²


def check_pixels(cam: CameraModel, uv: np.ndarray, field: str = "points") -> np.ndarray:
    """(n, 2) finite pixels inside the image, else GeoError naming the first bad one."""
    arr = np.asarray(uv, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GeoError("points must be a list of [u, v] pairs", field)
    bad = ~np.isfinite(arr).all(axis=1) | ~cam.in_frame(np.nan_to_num(arr, nan=-1e9))
    if bad.any():
        i = int(np.argmax(bad))
        raise GeoError(
            f"point {arr[i].tolist()} is not inside the {cam.width}x{cam.height} image",
            f"{field}[{i}]",
        )
    return arr


def _cast(site: Site, cam: CameraModel, uv: np.ndarray) -> CastResult:
    """Rays of pixels, cast on the terrain."""
    return site.cast(cam.pixels_to_rays(uv))


def _terrain_gradient(site: Site, res, ok: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    """∂h/∂e, ∂h/∂n at the hits (bilinear cell slope through the exact frame Jacobian)."""
    h = site.terrain.heights
    col, row = res.col[ok], res.row[ok]
    i = np.clip(np.floor(col).astype(int), 0, h.shape[1] - 2)
    j = np.clip(np.floor(row).astype(int), 0, h.shape[0] - 2)
    p, q = col - i, row - j
    h00, h10, h01, h11 = h[j, i], h[j, i + 1], h[j + 1, i], h[j + 1, i + 1]
    e3 = h00 - h10 - h01 + h11
    dcol, drow = (h10 - h00) + e3 * q, (h01 - h00) + e3 * p
    e, n = (v[ok] for v in res.ground_offsets())
    step = 1.0
    ce, re_ = site.frame.enu_to_colrow(e + step, n)
    cw, rw = site.frame.enu_to_colrow(e - step, n)
    cn, rn = site.frame.enu_to_colrow(e, n + step)
    cs, rs = site.frame.enu_to_colrow(e, n - step)
    de = dcol * (ce - cw) / (2 * step) + drow * (re_ - rw) / (2 * step)
    dn = dcol * (cn - cs) / (2 * step) + drow * (rn - rs) / (2 * step)
    return np.column_stack([de, dn])


def locate(
    site: Site,
    cam: CameraModel,
    uv: np.ndarray,
    sig: Sigmas = Sigmas(),
    with_uncertainty: bool = True,
) -> Located:
    """Where on the terrain each pixel looks, with a 1-sigma ground error ellipse."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    n = len(uv)
    res = _cast(site, cam, uv)
    ok = res.status == LOCATED
    e, no = res.ground_offsets()
    lon, lat = np.full(n, np.nan), np.full(n, np.nan)
    if ok.any():
        lon[ok], lat[ok] = site.frame.enu_to_lonlat(e[ok], no[ok])
    height = np.where(ok, res.height, np.nan)
    hn = 1.0 / np.sqrt(1.0 + res.rise**2)  # horizontal share of the unit ray
    range_m = np.where(ok, res.distance / hn, np.nan)
    c = curvature_coefficient(site.refraction_k)
    inc = np.full(n, np.nan)
    if ok.any():
        grad = _terrain_gradient(site, res, ok)
        normal = np.column_stack([-grad, np.ones(len(grad))])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        ray = np.column_stack([res.horiz[ok], res.rise[ok] + 2 * c * res.distance[ok]])
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        inc[ok] = np.degrees(np.arcsin(np.clip(np.abs((ray * normal).sum(axis=1)), 0, 1)))
    grazing = ok & (inc < site.grazing_deg)
    cov = np.full((n, 2, 2), np.nan)
    if with_uncertainty and ok.any():
        cov = _covariance(site, cam, uv, res, ok, sig, c)
    return Located(
        [STATUS_NAMES[s] for s in res.status],
        lon,
        lat,
        height,
        range_m,
        res.ground,
        inc,
        grazing,
        e,
        no,
        ellipse_of(cov),
        cov,
    )


def _covariance(
    site: Site,
    cam: CameraModel,
    uv: np.ndarray,
    res,
    ok: np.ndarray,  # type: ignore[no-untyped-def]
    sig: Sigmas,
    c: float,
) -> np.ndarray:
    """East/north covariance from pixel + calibration noise (finite-difference Jacobian)
    and DEM height error (the hit slides along the ray by δh / f'(D))."""
    n = len(uv)
    d = 0.5
    offs = np.array([[d, 0], [-d, 0], [0, d], [0, -d]])
    probe = (uv[ok][:, None, :] + offs[None]).reshape(-1, 2)
    probe[:, 0] = np.clip(probe[:, 0], -0.5, cam.width - 0.5)
    probe[:, 1] = np.clip(probe[:, 1], -0.5, cam.height - 0.5)
    pr = _cast(site, cam, probe)
    pts = np.column_stack(pr.ground_offsets())
    pts[pr.status != LOCATED] = np.nan
    pts = pts.reshape(-1, 4, 2)
    du = probe.reshape(-1, 4, 2)[:, 0, 0] - probe.reshape(-1, 4, 2)[:, 1, 0]
    dv = probe.reshape(-1, 4, 2)[:, 2, 1] - probe.reshape(-1, 4, 2)[:, 3, 1]
    ju = (pts[:, 0] - pts[:, 1]) / du[:, None]
    jv = (pts[:, 2] - pts[:, 3]) / dv[:, None]
    su2 = sig.pixel_px**2 + (math.radians(sig.calibration_deg) * cam.k[0, 0]) ** 2
    sv2 = sig.pixel_px**2 + (math.radians(sig.calibration_deg) * cam.k[1, 1]) ** 2
    cpx = su2 * ju[:, :, None] * ju[:, None, :] + sv2 * jv[:, :, None] * jv[:, None, :]
    u = res.horiz[ok]
    slide = _dem_sigma(site, res, ok, sig) / np.maximum(np.abs(res.slope_rel[ok]), 1e-6)
    cdem = (slide**2)[:, None, None] * u[:, :, None] * u[:, None, :]
    out = np.full((n, 2, 2), np.nan)
    out[ok] = cpx + cdem
    return out


def _dem_sigma(site: Site, res: CastResult, ok: np.ndarray, sig: Sigmas) -> np.ndarray | float:
    """The terrain's vertical 1-sigma at each hit: the site's per-cell one, else Sigmas'."""
    g = site.height_sigma
    if g is None:
        return sig.dem_m
    e, n = res.ground_offsets()
    x, y = site.frame.to_dem.transform(e[ok], n[ok])
    got = g.sample(np.asarray(x), np.asarray(y))
    return np.where(np.isfinite(got), got, sig.dem_m)


def ellipse_of(cov: np.ndarray) -> np.ndarray:
    """(semi_major, semi_minor, azimuth of the major axis in degrees from north)."""
    out = np.full((len(cov), 3), np.nan)
    good = np.isfinite(cov).all(axis=(1, 2))
    if good.any():
        w, v = np.linalg.eigh(cov[good])
        major = v[:, :, 1]
        out[good, 0] = np.sqrt(np.maximum(w[:, 1], 0))
        out[good, 1] = np.sqrt(np.maximum(w[:, 0], 0))
        out[good, 2] = np.degrees(np.arctan2(major[:, 0], major[:, 1])) % 180.0
    return out


@dataclass(frozen=True)
class Projected:
    """Per-point results of `project`."""

    uv: np.ndarray
    depth: np.ndarray
    in_frame: np.ndarray
    visible: np.ndarray
    height: np.ndarray


def ground_enu(
    site: Site, lon: np.ndarray, lat: np.ndarray, height: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Ground points as the camera's straight-ray ENU (n, 3) (earth curvature and refraction
    folded into the height), and their heights (from the DEM where not given)."""
    lon, lat = np.asarray(lon, float), np.asarray(lat, float)
    e, n = site.frame.lonlat_to_enu(lon, lat)
    h = site.frame.ground_height(e, n) if height is None else np.asarray(height, float)
    if height is not None:
        missing = ~np.isfinite(h)
        if missing.any():
            h = h.copy()
            h[missing] = site.frame.ground_height(e[missing], n[missing])
    return straight_enu(site, e, n, h), h


def straight_enu(site: Site, e: np.ndarray, n: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Ground offsets (e, n) at heights h as the camera's straight-ray ENU (n, 3): the
    offsets scaled to the tangent plane, earth curvature and refraction folded into z."""
    f = ground_scale(np.where(np.isfinite(h), h, site.camera_h))
    e, n = e / f, n / f  # ground offsets -> the tangent plane the ray lives in
    c = curvature_coefficient(site.refraction_k)
    z = h - site.camera_h - c * (e * e + n * n)
    return np.column_stack([e, n, z])


def project(
    site: Site, cam: CameraModel, lon: np.ndarray, lat: np.ndarray, height: np.ndarray | None = None
) -> Projected:
    """Pixels of ground points (height from the DEM where not given), with occlusion."""
    enu, h = ground_enu(site, lon, lat, height)
    e, n = enu[:, 0], enu[:, 1]
    dist = np.hypot(e, n)
    uv, depth = cam.project_enu(enu)
    inside = np.isfinite(uv).all(axis=1) & (depth > 0)
    inside &= cam.in_frame(np.nan_to_num(uv, nan=-1e9))
    visible = np.zeros(len(e), bool)
    test = np.isfinite(h) & (depth > 0) & (dist > site.min_range_m)
    if test.any():
        dirs = enu[test] / np.linalg.norm(enu[test], axis=1, keepdims=True)
        tol = np.maximum(0.75 * site.terrain.cell_m, 0.002 * dist[test])
        res = site.cast(dirs, dist[test] - tol)
        # blocked by terrain, or the camera is inside it
        visible[test] = ~np.isin(res.status, (LOCATED, BELOW_TERRAIN))
    return Projected(uv, depth, inside, visible, h)
