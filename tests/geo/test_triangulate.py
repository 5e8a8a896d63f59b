"""Triangulation on the real Aletsch DEM: exact rays, DLT, covariance vs Monte Carlo, fallback.

Pixels of known ground points are made here by an independent projection (pyproj
geodetic -> ECEF, an ENU basis from finite differences of pyproj, a pinhole or OpenCV's
projectPoints), never by the code under test.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
import pytest
from pyproj import Transformer

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.dem import DemGrid, prepare_dem
from app.geo.local import LocalFrame
from app.geo.triangulate import (
    Ray,
    enu_cov,
    horizontal_sigma,
    ray_of,
    ray_sigma_rad,
    to_geodetic,
    triangulate,
)
from tests.conftest import DEMS

TO_ECEF = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
MAST_M = 30.0
W, H = 1920, 1080


@lru_cache(maxsize=1)
def _grid() -> DemGrid:
    return prepare_dem((DEMS / "aletsch_aster_25m_epsg21781.tif").read_bytes(), 0).grid


def _ground(x: float, y: float) -> tuple[float, float, float]:
    """(lon, lat, height) of the DEM surface at LV03 (x, y)."""
    g = _grid()
    h = float(g.sample(np.array([x]), np.array([y]))[0])
    lon, lat = g.link.to_wgs84(np.array([x]), np.array([y]))
    assert math.isfinite(h)
    return float(lon[0]), float(lat[0]), h


def _ecef(lon: float, lat: float, h: float) -> np.ndarray:
    return np.array(TO_ECEF.transform(lon, lat, h), float)


def _enu_basis(lon: float, lat: float, h: float) -> np.ndarray:
    """Rows east, north, up at a point, from finite differences of pyproj (independent)."""
    d = 1e-6
    e = _ecef(lon + d, lat, h) - _ecef(lon - d, lat, h)
    n = _ecef(lon, lat + d, h) - _ecef(lon, lat - d, h)
    e, n = e / np.linalg.norm(e), n / np.linalg.norm(n)
    return np.vstack([e, n, np.cross(e, n)])


class Cam:
    """A camera on a mast on the DEM, aimed at a target, with its own projection."""

    def __init__(self, x: float, y: float, aim: np.ndarray, dist: tuple = (0, 0, 0, 0, 0)):
        self.lon, self.lat, ground = _ground(x, y)
        self.h = ground + MAST_M
        self.c = _ecef(self.lon, self.lat, self.h)
        self.enu = _enu_basis(self.lon, self.lat, self.h)
        v = self.enu @ (aim - self.c)
        az = math.degrees(math.atan2(v[0], v[1]))
        el = math.degrees(math.atan2(v[2], math.hypot(v[0], v[1])))
        self.model = CameraModel.at_ptz(
            Intrinsics.linear(1800, 1800, 959.5, 539.5, dist), Mount(), az, el, 1.0, W, H
        )
        self.frame = LocalFrame.build(_grid(), self.lat, self.lon, 5000.0)

    def pixel(self, p: np.ndarray) -> np.ndarray:
        """Pixel of an ECEF point: rotate to ENU, to the camera, then project."""
        cam = self.model.r @ (self.enu @ (p - self.c))
        assert cam[2] > 0
        if not np.any(self.model.dist):
            uv = self.model.k @ (cam / cam[2])
            return uv[:2]
        uv, _ = cv2.projectPoints(
            cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), self.model.k, self.model.dist
        )
        return uv.reshape(2)

    def ray(self, p: np.ndarray, sigma: float = 1e-3) -> Ray:
        o, d = ray_of(self.frame, self.h, self.model, self.pixel(p))
        return Ray(o, d, sigma)


# target area in the middle of the DEM; cameras 1.5-3 km away, 45-105 degrees apart, on
# the slopes south-west of it (from where the app's caster sees every target point)
TARGET_XY = (646_000.0, 145_000.0)
CAMS_XY = [
    (
        TARGET_XY[0] + r * math.sin(math.radians(az)),
        TARGET_XY[1] + r * math.cos(math.radians(az)),
    )
    for az, r in ((195.0, 1800.0), (240.0, 2300.0), (300.0, 2300.0))
]


@lru_cache(maxsize=1)
def _cams() -> list[Cam]:
    aim = _ecef(*_ground(*TARGET_XY))
    dists = [(0, 0, 0, 0, 0), (-0.08, 0.02, 0.0005, -0.0003, 0.0), (0, 0, 0, 0, 0)]
    return [Cam(x, y, aim, d) for (x, y), d in zip(CAMS_XY, dists, strict=True)]


def _targets() -> list[np.ndarray]:
    offs = [(0, 0), (-350, 220), (300, -280), (180, 330), (-260, -300)]
    return [_ecef(*_ground(TARGET_XY[0] + dx, TARGET_XY[1] + dy)) for dx, dy in offs]


def test_geometry_is_as_described() -> None:
    cams, pts = _cams(), _targets()
    for c in cams:
        for p in pts:
            assert 1400 < np.linalg.norm(p - c.c) < 3200
            uv = c.pixel(p)
            assert 0 <= uv[0] < W and 0 <= uv[1] < H


@pytest.mark.parametrize("which", [(0, 1), (1, 2), (0, 2), (0, 1, 2)])
def test_noise_free_rays_meet_at_the_ground_point(which: tuple[int, ...]) -> None:
    cams = _cams()
    for p in _targets():
        rays = [cams[i].ray(p) for i in which]
        fused = triangulate(rays, min_angle_deg=5.0)
        assert fused is not None
        assert np.linalg.norm(fused.point_ecef - p) < 0.01
        assert np.linalg.norm(fused.dlt_point_ecef - p) < 0.01
        assert fused.residuals_rad.shape == (len(which),)
        assert fused.residuals_rad.max() < 1e-6
        assert fused.angle_deg > 20
        # back to geodetic with the same ellipsoidal convention: the DEM height returns
        lat, lon, h = to_geodetic(fused.point_ecef)
        lon_t, lat_t, h_t = TO_ECEF.transform(*p, direction="INVERSE")
        assert h == pytest.approx(h_t, abs=0.03)
        assert lat == pytest.approx(lat_t, abs=1e-8) and lon == pytest.approx(lon_t, abs=1e-8)


def test_ray_origin_and_direction_are_exact() -> None:
    c = _cams()[1]  # the distorted one
    p = _targets()[2]
    o, d = ray_of(c.frame, c.h, c.model, c.pixel(p))
    assert np.linalg.norm(o - c.c) < 1e-6
    true = (p - c.c) / np.linalg.norm(p - c.c)
    assert math.degrees(math.acos(min(1.0, float(d @ true)))) < 1e-6
    assert np.linalg.norm(d) == pytest.approx(1.0)


def _perturb(d: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """d turned by N(0, sigma) about two axes perpendicular to it."""
    a = np.cross(d, [0.3, -0.5, 0.8])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    x, y = rng.normal(0, sigma, 2)
    out = d + x * a + y * b
    return out / np.linalg.norm(out)


@pytest.mark.parametrize("which", [(0, 1), (0, 1, 2)])
def test_covariance_matches_monte_carlo(which: tuple[int, ...]) -> None:
    cams, p = _cams(), _targets()[1]
    sigmas = [8e-4, 1.5e-3, 1.1e-3]
    rays = [cams[i].ray(p, sigmas[i]) for i in which]
    fused = triangulate(rays)
    assert fused is not None
    rng = np.random.default_rng(20261217)
    samples = []
    for _ in range(2000):
        noisy = [
            Ray(r.origin_ecef, _perturb(r.direction_ecef, r.sigma_rad, rng), r.sigma_rad)
            for r in rays
        ]
        f = triangulate(noisy)
        assert f is not None
        samples.append(f.point_ecef)
    s = np.array(samples)
    mc = np.cov(s.T)
    w_an, v_an = np.linalg.eigh(fused.cov_ecef)
    w_mc = np.linalg.eigvalsh(mc)
    ratio = np.sqrt(w_mc / w_an)
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    # and along the analytical principal axes
    along = np.sqrt(np.einsum("ij,jk,ki->i", v_an.T, mc, v_an) / w_an)
    assert np.all(np.abs(along - 1) < 0.2), along
    assert np.linalg.norm(s.mean(axis=0) - p) < 0.2 * math.sqrt(w_an[-1])
    # the ENU view of it: a horizontal radius of metres, not centimetres or kilometres
    lat, lon, _ = to_geodetic(fused.point_ecef)
    cov_enu = enu_cov(lat, lon, fused.cov_ecef)
    assert np.allclose(np.linalg.eigvalsh(cov_enu), w_an)
    assert 0.5 < horizontal_sigma(cov_enu) < 10


def test_near_parallel_rays_fall_back() -> None:
    c = _cams()[0]
    p = _targets()[0]
    o = c.c
    d = (p - o) / np.linalg.norm(p - o)
    # a second camera 1 degree away as seen from the point
    side = np.cross(d, c.enu[2])
    side /= np.linalg.norm(side)
    rng_m = float(np.linalg.norm(p - o))
    o2 = o + side * rng_m * math.tan(math.radians(1.0))
    d2 = (p - o2) / np.linalg.norm(p - o2)
    rays = [Ray(o, d, 1e-3), Ray(o2, d2, 1e-3)]
    assert triangulate(rays, min_angle_deg=5.0) is None
    near = triangulate(rays, min_angle_deg=0.5)
    assert near is not None and 0.9 < near.angle_deg < 1.1
    assert np.linalg.norm(near.point_ecef - p) < 0.05


def test_fewer_than_two_rays_and_points_behind() -> None:
    cams, p = _cams(), _targets()[0]
    assert triangulate([]) is None
    assert triangulate([cams[0].ray(p)]) is None
    good = [cams[0].ray(p), cams[1].ray(p)]
    # the second ray turned round: the lines still cross, but behind that camera
    back = Ray(good[1].origin_ecef, -good[1].direction_ecef, 1e-3)
    assert triangulate([good[0], back]) is None
    with pytest.raises(ValueError):
        triangulate([good[0], Ray(good[1].origin_ecef, good[1].direction_ecef, 0.0)])


def test_weights_follow_sigmas() -> None:
    """A precise ray keeps the point on itself: its residual is the smaller one."""
    cams, p = _cams(), _targets()[3]
    rng = np.random.default_rng(5)
    rays = []
    for c, s in zip(cams[:2], (1e-4, 3e-3), strict=True):
        r = c.ray(p, s)
        rays.append(Ray(r.origin_ecef, _perturb(r.direction_ecef, 2e-3, rng), s))
    fused = triangulate(rays)
    assert fused is not None
    assert fused.residuals_rad[0] < 0.05 * fused.residuals_rad[1]


def test_refraction_option_recovers_the_chord() -> None:
    """Apparent rays lifted by k·D/(2R) above the chord meet at the point again with k."""
    cams, p, k = _cams(), _targets()[1], 0.13
    rays = []
    for c in cams[:2]:
        chord = (p - c.c) / np.linalg.norm(p - c.c)
        up = c.enu[2]
        w = up - (up @ chord) * chord
        w /= np.linalg.norm(w)
        lift = k * float(np.linalg.norm(p - c.c)) / (2 * 6_371_000.0)
        rays.append(Ray(c.c, math.cos(lift) * chord + math.sin(lift) * w, 1e-3))
    plain, fixed = triangulate(rays), triangulate(rays, refraction_k=k)
    assert plain is not None and fixed is not None
    assert np.linalg.norm(plain.point_ecef - p) > 0.03  # several cm high
    assert np.linalg.norm(fixed.point_ecef - p) < 0.005


def test_ray_sigma() -> None:
    s = ray_sigma_rad(1.0, 1800.0, 0.05)
    assert s == pytest.approx(math.sqrt((1 / 1800) ** 2 + math.radians(0.05) ** 2))


def test_ray_agrees_with_the_single_camera_dem_hit() -> None:
    """The app's caster (refraction off) puts the pixel's DEM hit on this ECEF line."""
    from app.geo.georef import locate
    from tests.geo.helpers import site_for

    for c in _cams():
        site = site_for(_grid(), c.lon, c.lat, c.h, k=0.0, max_range=5000.0)
        uv = np.array([c.pixel(p) for p in _targets()])
        loc = locate(site, c.model, uv, with_uncertainty=False)
        assert all(s == "located" for s in loc.status)
        for i, q in enumerate(uv):
            o, d = ray_of(c.frame, c.h, c.model, q)
            hit = _ecef(float(loc.lon[i]), float(loc.lat[i]), float(loc.height[i]))
            off = hit - o
            assert float(np.linalg.norm(off - (off @ d) * d)) < 0.05
            assert float(np.linalg.norm(hit - _targets()[i])) < 0.05  # it sees the target
