"""Cross-camera triangulation: pixel rays in ECEF, DLT intersection, weighted refinement.

Frames and datum. A ray starts at the camera: its WGS84 lat/lon (the origin of its
`LocalFrame`) and `camera_h`, the camera height in the DEM's vertical datum, converted to
ECEF (EPSG:4978) as if that height were ellipsoidal (EPSG:4979). The geoid undulation N
is all but constant over a site (it changes by centimetres over kilometres), so every
camera of the site is shifted along the vertical by the same N: the relative geometry
is right, and a triangulated point converted back with `to_geodetic` the same way comes
back with its height in the DEM's datum, comparable to DEM heights and licence limits.
Horizontal positions are off by N·D/R at most (0.16 m at 10 km for N = 100 m).

Directions. `CameraModel.pixels_to_rays` gives unit directions in the camera's
east-north-up frame (true north, the tangent plane of the ellipsoid at the camera; see
app/geo/local.py); the exact ENU -> ECEF rotation at the camera's geodetic lat/lon
turns them into ECEF. Straight ECEF lines carry the earth's curvature exactly, so the
curvature term the single-camera caster adds (app/geo/raycast.py) is not needed here.
Refraction bends a line of sight by k·D/(2R) (the chord lies below the apparent ray by
k·D²/(2R): 4 cm at 2 km, 9 cm at 3 km for k = 0.13), a few per cent of a calibration
sigma of 0.05°; `triangulate(..., refraction_k=k)` removes it with one re-solve.

Solution. The seed's linear form first: each ray is an equivalent pinhole camera
M_i = K_i R_i [I | -C_i] (K_i = I, R_i's third row the ray) in a local Cartesian frame
(ECEF translated to the mean camera and scaled, for conditioning), its observation
p_i = R_i d_i; the two independent rows of p_i × (M_i P) = 0 of every camera are stacked
and the SVD gives P. Then Levenberg-Marquardt on the angular residuals of every ray,
weighted by 1/sigma_rad, and the covariance (JᵀWJ)⁻¹ of the point (3x3, m², ECEF axes).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from pyproj import CRS
from scipy.optimize import least_squares

from app.geo.camera import CameraModel
from app.geo.crs import transformer
from app.geo.local import EARTH_RADIUS_M, LocalFrame

ECEF = CRS.from_epsg(4978)
GEODETIC_3D = CRS.from_epsg(4979)


@dataclass(frozen=True)
class Ray:
    """A line of sight: ECEF origin (m), unit ECEF direction, 1-sigma angular error (rad)."""

    origin_ecef: np.ndarray
    direction_ecef: np.ndarray
    sigma_rad: float


@dataclass(frozen=True)
class Fused:
    """A triangulated point: ECEF position and covariance (m²), the widest pair's
    intersection angle, each ray's angular residual (rad) and the linear (DLT) point."""

    point_ecef: np.ndarray
    cov_ecef: np.ndarray
    angle_deg: float
    residuals_rad: np.ndarray
    dlt_point_ecef: np.ndarray


def enu_to_ecef_matrix(lat: float, lon: float) -> np.ndarray:
    """3x3 rotation whose columns are east, north, up at a geodetic lat/lon (degrees)."""
    p, lam = math.radians(lat), math.radians(lon)
    sp, cp, sl, cl = math.sin(p), math.cos(p), math.sin(lam), math.cos(lam)
    return np.array(
        [
            [-sl, -sp * cl, cp * cl],
            [cl, -sp * sl, cp * sl],
            [0.0, cp, sp],
        ]
    )


def to_ecef(lat: float, lon: float, h: float) -> np.ndarray:
    """ECEF (m) of a geodetic point, h taken as ellipsoidal (see the module docstring)."""
    x, y, z = transformer(GEODETIC_3D, ECEF).transform(lon, lat, h)
    return np.array([x, y, z], float)


def to_geodetic(p_ecef: np.ndarray) -> tuple[float, float, float]:
    """(lat, lon, h) of an ECEF point; h is in the cameras' height datum (module docstring)."""
    x, y, z = (float(v) for v in np.asarray(p_ecef, float).reshape(3))
    lon, lat, h = transformer(ECEF, GEODETIC_3D).transform(x, y, z)
    return float(lat), float(lon), float(h)


def ray_of(
    frame: LocalFrame, camera_h: float, model: CameraModel, uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(origin_ecef, unit direction_ecef) of one pixel (u, v) of a camera (undistorted)."""
    d_enu = model.pixels_to_rays(np.asarray(uv, float).reshape(1, 2))[0]
    d = enu_to_ecef_matrix(frame.lat, frame.lon) @ d_enu
    return to_ecef(frame.lat, frame.lon, camera_h), d / np.linalg.norm(d)


def ray_sigma_rad(pixel_sigma_px: float, focal_px: float, calibration_deg: float) -> float:
    """1-sigma angular error of a ray: pixel noise over the focal length and calibration."""
    return math.hypot(pixel_sigma_px / focal_px, math.radians(calibration_deg))


def enu_cov(lat: float, lon: float, cov_ecef: np.ndarray) -> np.ndarray:
    """An ECEF covariance (3x3) rotated into east-north-up at lat/lon (degrees)."""
    r = enu_to_ecef_matrix(lat, lon)
    return r.T @ np.asarray(cov_ecef, float) @ r


def horizontal_sigma(cov_enu: np.ndarray) -> float:
    """1-sigma horizontal radius: sqrt of the larger eigenvalue of the east-north block."""
    w = np.linalg.eigvalsh(np.asarray(cov_enu, float)[:2, :2])
    return float(math.sqrt(max(float(w[-1]), 0.0)))


def widest_angle_deg(directions: np.ndarray) -> float:
    """Largest intersection angle (acute, degrees) between any two of the unit directions."""
    best = 0.0
    for a, b in itertools.combinations(range(len(directions)), 2):
        c = abs(float(directions[a] @ directions[b]))
        best = max(best, math.degrees(math.acos(min(1.0, c))))
    return best


def _basis(d: np.ndarray) -> np.ndarray:
    """A rotation whose rows (a, b, d) are orthonormal, right-handed, third row d."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(helper, d)
    a /= np.linalg.norm(a)
    return np.vstack([a, np.cross(d, a), d])


def dlt(centres: np.ndarray, rots: np.ndarray, obs: np.ndarray) -> np.ndarray | None:
    """Linear triangulation: P with p_i × (M_i P) = 0, M_i = R_i [I | -C_i] (None at infinity).

    centres (n, 3) and rots (n, 3, 3) are in a well-conditioned local frame; obs (n, 3)
    are the homogeneous normalised image points.
    """
    rows = []
    for c, r, p in zip(centres, rots, obs, strict=True):
        m = np.hstack([r, (-r @ c)[:, None]])
        # two independent rows of the cross product p × (M P) = 0
        rows.append(p[0] * m[2] - p[2] * m[0])
        rows.append(p[1] * m[2] - p[2] * m[1])
    vt = np.linalg.svd(np.asarray(rows))[2]
    hp = vt[-1]
    if abs(hp[3]) < 1e-12 * np.linalg.norm(hp[:3]):
        return None
    return hp[:3] / hp[3]


def _residuals(x: np.ndarray, c: np.ndarray, rots: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted angular residuals (2 per ray) of the point x."""
    v = np.einsum("nij,nj->ni", rots, x[None] - c)
    return (np.arctan2(v[:, :2], v[:, 2:3]) * w[:, None]).ravel()


def _jacobian(x: np.ndarray, c: np.ndarray, rots: np.ndarray, w: np.ndarray) -> np.ndarray:
    """d residuals / d x: atan2(v_k, v_z) derivatives through v = R (x - c)."""
    v = np.einsum("nij,nj->ni", rots, x[None] - c)
    rows = []
    for i in range(len(c)):
        vz = v[i, 2]
        for k in (0, 1):
            den = v[i, k] ** 2 + vz**2
            rows.append(w[i] * (vz * rots[i, k] - v[i, k] * rots[i, 2]) / den)
    return np.asarray(rows)


def _refracted(rays: list[Ray], point: np.ndarray, k: float) -> list[Ray]:
    """Rays turned down by k·D/(2R) in their vertical plane: the chord to the point."""
    out = []
    for ray in rays:
        lat, lon, _ = to_geodetic(ray.origin_ecef)
        up = enu_to_ecef_matrix(lat, lon)[:, 2]
        d = np.asarray(ray.direction_ecef, float)
        d = d / np.linalg.norm(d)
        w = up - (up @ d) * d
        norm = float(np.linalg.norm(w))
        dist = float(np.linalg.norm(point - ray.origin_ecef))
        if norm < 1e-9:
            out.append(ray)
            continue
        delta = k * dist / (2 * EARTH_RADIUS_M)
        nd = math.cos(delta) * d - math.sin(delta) * w / norm
        out.append(Ray(ray.origin_ecef, nd / np.linalg.norm(nd), ray.sigma_rad))
    return out


def _solve(rays: list[Ray]) -> Fused | None:
    """DLT then weighted refinement for valid rays (no angle check)."""
    origins = np.array([np.asarray(r.origin_ecef, float) for r in rays])
    dirs = np.array([np.asarray(r.direction_ecef, float) for r in rays])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sig = np.array([float(r.sigma_rad) for r in rays])
    if not (np.isfinite(sig).all() and (sig > 0).all()):
        raise ValueError("every ray needs a positive, finite sigma_rad")
    mean = origins.mean(axis=0)
    scale = float(np.sqrt(((origins - mean) ** 2).sum(axis=1).mean())) or 1.0
    local = (origins - mean) / scale
    rots = np.array([_basis(d) for d in dirs])
    obs = np.einsum("nij,nj->ni", rots, dirs)  # the ray in its own camera: (0, 0, 1)
    p_dlt = dlt(local, rots, obs)
    if p_dlt is None:
        return None
    c_m = origins - mean
    x0 = p_dlt * scale
    w = 1.0 / sig
    if np.any(np.einsum("ni,ni->n", dirs, x0[None] - c_m) <= 0):
        return None  # the lines meet behind a camera
    fit = least_squares(_residuals, x0, jac=_jacobian, args=(c_m, rots, w), method="lm")
    x = fit.x
    depth = np.einsum("ni,ni->n", dirs, x[None] - c_m)
    if np.any(depth <= 0):
        return None
    j = _jacobian(x, c_m, rots, w)
    try:
        cov = np.linalg.inv(j.T @ j)
    except np.linalg.LinAlgError:
        return None
    resid = np.hypot(*_residuals(x, c_m, rots, np.ones(len(rays))).reshape(-1, 2).T)
    return Fused(x + mean, 0.5 * (cov + cov.T), widest_angle_deg(dirs), resid, p_dlt * scale + mean)


def triangulate(
    rays: list[Ray], min_angle_deg: float = 5.0, refraction_k: float = 0.0
) -> Fused | None:
    """The rays' weighted least-squares intersection, or None: fewer than 2 rays, the
    widest pair's intersection angle under `min_angle_deg`, or the point behind a camera.

    `refraction_k` > 0 turns each apparent ray down onto its chord (module docstring).
    """
    if len(rays) < 2:
        return None
    dirs = np.array([np.asarray(r.direction_ecef, float) for r in rays])
    norms = np.linalg.norm(dirs, axis=1)
    if not (np.isfinite(dirs).all() and (norms > 0).all()):
        return None
    if widest_angle_deg(dirs / norms[:, None]) < min_angle_deg:
        return None
    fused = _solve(rays)
    if fused is None or refraction_k == 0.0:
        return fused
    return _solve(_refracted(rays, fused.point_ecef, refraction_k))
