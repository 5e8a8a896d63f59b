"""The independent ECEF reference (tests/geo/reference.py) against closed forms and pyproj."""

from __future__ import annotations

import math
import time

import numpy as np
import pyproj
import pytest
from affine import Affine
from scipy.ndimage import map_coordinates
from scipy.optimize import brentq

from tests.geo.reference import (
    bilinear,
    ecef_ray_hits,
    enu_basis,
    enu_to_ecef_dirs,
    geodetic_to_ecef,
    radius_of_curvature,
)

GEOD = pyproj.Geod(ellps="WGS84")
LAT_G, LON_G = 25.8, 114.9  # Ganzhou area, UTM 50N
LAT_B, LON_B = 46.95, 7.44  # Bern, CH1903 / LV03
LV03_PROJ = (
    "+proj=somerc +lat_0=46.9524055555556 +lon_0=7.43958333333333 +k_0=1 +x_0=600000 "
    "+y_0=200000 +ellps=bessel +units=m +no_defs +type=crs"
)
TOWGS84_CH = "+towgs84=674.374,15.056,405.346,0,0,0,0"


def grid(crs: pyproj.CRS, lon: float, lat: float, half_m: float, cell: float, fn):
    """A north-up DEM centred on (lon, lat) with heights fn(dx, dy) of grid offsets."""
    x0, y0 = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(lon, lat)
    n = int(round(2 * half_m / cell))
    left, top = x0 - n * cell / 2, y0 + n * cell / 2
    t = Affine(cell, 0, left, 0, -cell, top)
    xs = left + cell * (np.arange(n) + 0.5)
    ys = top - cell * (np.arange(n) + 0.5)
    xx, yy = np.meshgrid(xs, ys)
    return fn(xx - x0, yy - y0).astype(np.float32), t, (x0, y0)


def ray(az_deg: float, dep_rad: float) -> list[float]:
    """ENU unit direction at true azimuth az_deg, dep_rad below the horizontal."""
    a = math.radians(az_deg)
    c = math.cos(dep_rad)
    return [math.sin(a) * c, math.cos(a) * c, -math.sin(dep_rad)]


def sphere_ray_height(theta: float, h: float, dep: float, r: float) -> float:
    """Height over a radius-r sphere at central angle theta of a ray from h, dep down."""
    # the line's distance from the centre is (r + h)·cos(dep), its foot at angle dep
    return (r + h) * math.cos(dep) / math.cos(theta - dep) - r


def sphere_hit_distance(h: float, dep: float, r: float, h0: float) -> float:
    """Ground distance (on radius r) where the ray meets the concentric sphere r + h0."""
    return r * (dep - math.acos((r + h) * math.cos(dep) / (r + h0)))


def depression_for(d: float, h: float, r: float, h0: float) -> float:
    """The depression whose straight ray from h meets height h0 at ground distance d."""
    return brentq(lambda a: sphere_ray_height(d / r, h, a, r) - h0, 1e-7, 0.7, xtol=1e-15)


def on_ray_m(res: dict, lat: float, lon: float, h: float, dirs: np.ndarray) -> np.ndarray:
    """Distance of each returned hit (lat, lon, ellipsoidal h) from its ECEF ray line."""
    cam = geodetic_to_ecef(lon, lat, h)[0]
    p = geodetic_to_ecef(res["lon"], res["lat"], res["h_ellps"]) - cam
    d = enu_to_ecef_dirs(lat, lon, dirs)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.linalg.norm(p - np.sum(p * d, axis=1, keepdims=True) * d, axis=1)


# --- bilinear ---------------------------------------------------------------------------


def test_bilinear_reproduces_planes_under_any_affine():
    """Bilinear is exact on planes; a rotated, sheared affine only changes the indexing."""
    rng = np.random.default_rng(0)
    t = Affine(20.0, 3.0, 1000.0, -2.0, -25.0, 5000.0)
    rows, cols = 40, 50
    jj, ii = np.mgrid[0:rows, 0:cols]
    cx, cy = t * (ii + 0.5, jj + 0.5)
    heights = 7.0 + 0.3 * cx - 0.2 * cy
    u = rng.uniform(0.5, cols - 0.5, 500)
    v = rng.uniform(0.5, rows - 0.5, 500)
    x, y = t * (u, v)
    got = bilinear(heights, t, x, y)
    assert np.allclose(got, 7.0 + 0.3 * x - 0.2 * y, atol=1e-9)
    # same as scipy on a random surface (integer index = cell centre)
    rnd = rng.normal(size=(rows, cols))
    ref = map_coordinates(rnd, [v - 0.5, u - 0.5], order=1)
    assert np.allclose(bilinear(rnd, t, x, y), ref, atol=1e-12)


def test_bilinear_extent_and_no_data():
    """NaN outside the cell-centre extent and in every cell touching a no-data cell."""
    t = Affine(10.0, 0, 0.0, 0, -10.0, 100.0)
    h = np.arange(100, dtype=np.float64).reshape(10, 10)
    # corner cell centres are inside, a hair beyond them is not
    assert bilinear(h, t, 5.0, 95.0) == 0.0
    assert bilinear(h, t, 95.0, 5.0) == 99.0
    assert np.isnan(bilinear(h, t, 4.999, 95.0))
    assert np.isnan(bilinear(h, t, 95.0, 4.999))
    h[4, 4] = np.nan  # centre (45, 55)
    assert np.isnan(bilinear(h, t, 40.0, 50.0))
    assert np.isnan(bilinear(h, t, 50.0, 60.0))
    assert np.isfinite(bilinear(h, t, 56.0, 55.0))
    assert np.isfinite(bilinear(h, t, 45.0, 66.0))


# --- frames -----------------------------------------------------------------------------


def test_enu_basis_matches_pyproj_finite_differences():
    """Up is the ellipsoid normal, east and north follow lon and lat (pyproj ECEF)."""
    for lat, lon in ((LAT_G, LON_G), (LAT_B, LON_B), (-33.9, -70.6), (89.0, 10.0)):
        b = enu_basis(lat, lon)
        assert np.allclose(b @ b.T, np.eye(3), atol=1e-15)
        p = geodetic_to_ecef(
            [lon, lon, lon + 1e-6, lon], [lat, lat, lat, lat + 1e-6], [500.0, 501.0, 500.0, 500.0]
        )
        up, east, north = p[1] - p[0], p[2] - p[0], p[3] - p[0]
        assert np.allclose(up, b[2], atol=1e-8)
        assert np.allclose(east / np.linalg.norm(east), b[0], atol=1e-7)
        assert np.allclose(north / np.linalg.norm(north), b[1], atol=1e-7)
        d = enu_to_ecef_dirs(lat, lon, [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
        assert np.allclose(d, b[[2, 0]])


# --- closed forms -----------------------------------------------------------------------


@pytest.mark.parametrize(("h0", "h_cam"), [(0.0, 100.0), (1500.0, 1600.0)])
def test_flat_dem_matches_spherical_closed_form(h0, h_cam):
    """Flat UTM DEM: ground distance of the straight ray over the osculating sphere."""
    crs = pyproj.CRS("EPSG:32650")
    heights, t, _ = grid(crs, LON_G, LAT_G, 12_000.0, 40.0, lambda dx, dy: 0 * dx + h0)
    dirs, want = [], []
    for az in (0.0, 45.0, 90.0, 200.0, 300.0):
        r = radius_of_curvature(LAT_G, az)
        for d in (1000.0, 3000.0, 6000.0, 10_000.0):
            dep = depression_for(d, h_cam, r, h0)
            assert abs(sphere_hit_distance(h_cam, dep, r, h0) - d) < 1e-6
            # the parabolic form in the tangent plane: h − D·tan(a) + D²/(2R') = h0 with
            # R' = R + h0, i.e. D ≈ (h − h0) / tan(a) lengthened by the drop; its nadir on the
            # ellipsoid is at D·R/R' (0.7 m short of D at 3 km for h0 = 1500 m)
            ta, r1 = math.tan(dep), r + h0
            d_par = r1 * (ta - math.sqrt(ta * ta - 2 * (h_cam - h0) / r1))
            assert abs(d_par * r / r1 - d) < 0.5
            dirs.append(ray(az, dep))
            want.append(d)
    dirs = np.array(dirs)
    res = ecef_ray_hits(heights, t, crs, LAT_G, LON_G, h_cam, dirs)
    assert (res["status"] == "located").all()
    err = res["ground_distance_m"] - np.array(want)
    assert np.abs(err).max() < 0.02, err  # measured: < 4 mm at 10 km
    assert np.allclose(res["height"], h0)
    assert np.abs(res["h_ellps"] - h0).max() < 1e-4  # crossing refined to < 0.1 mm
    assert on_ray_m(res, LAT_G, LON_G, h_cam, dirs).max() < 1e-3
    x, y = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(
        res["lon"], res["lat"]
    )
    assert np.allclose(res["x"], x, atol=1e-6) and np.allclose(res["y"], y, atol=1e-6)
    # the ground distance is not the ENU tangent-plane horizontal distance: the nadir of an
    # ENU point at height H lies at ≈ D·R/(R + H) (2.4 m short at 10 km for H = 1500 m)
    horiz = res["range_m"] * np.hypot(dirs[:, 0], dirs[:, 1])
    shrink = horiz - res["ground_distance_m"]
    assert np.allclose(shrink, horiz * h0 / 6.37e6, atol=0.01 + horiz * 1e-6)


def _expected_hits(lon, lat, h_cam, azs, deps, terrain_at):
    """Ground distance of each ray's first crossing of terrain_at(lon, lat), sphere model."""
    out = []
    for az, dep in zip(azs, deps, strict=True):
        r = radius_of_curvature(lat, az)

        def gap(d, az=az, dep=dep, r=r):
            lo, la, _ = GEOD.fwd(lon, lat, az, d)
            return sphere_ray_height(d / r, h_cam, dep, r) - terrain_at(lo, la)

        out.append(brentq(gap, 5.0, 11_000.0, xtol=1e-9))
    return np.array(out)


def test_planar_sloping_dem_in_utm():
    """A plane in UTM grid coordinates: the hit agrees with a 1-D root on the sphere model."""
    crs = pyproj.CRS("EPSG:32650")
    to_utm = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x0, y0 = to_utm.transform(LON_G, LAT_G)

    def plane(dx, dy):
        return 40.0 + 0.03 * dx - 0.02 * dy

    heights, t, _ = grid(crs, LON_G, LAT_G, 12_000.0, 30.0, plane)
    azs = np.array([0.0, 60.0, 120.0, 170.0, 240.0, 290.0, 330.0])
    deps = np.radians([3.0, 5.0, 2.5, 8.0, 4.0, 6.0, 3.5])
    dirs = np.array([ray(a, d) for a, d in zip(azs, deps, strict=True)])
    h_cam = 300.0

    def terrain(lo, la):
        x, y = to_utm.transform(lo, la)
        return plane(x - x0, y - y0)

    want = _expected_hits(LON_G, LAT_G, h_cam, azs, deps, terrain)
    assert want.min() > 1500 and want.max() < 10_000
    res = ecef_ray_hits(heights, t, crs, LAT_G, LON_G, h_cam, dirs)
    assert (res["status"] == "located").all()
    assert np.abs(res["ground_distance_m"] - want).max() < 0.02
    assert np.allclose(res["height"], plane(res["x"] - x0, res["y"] - y0), atol=1e-4)
    assert np.abs(res["h_ellps"] - res["height"]).max() < 1e-4
    assert on_ray_m(res, LAT_G, LON_G, h_cam, dirs).max() < 1e-3


# --- datums -----------------------------------------------------------------------------


def _lv03_case():
    """A sloping CH1903 / LV03 DEM around Bern, its rays and pyproj transformers."""
    crs = pyproj.CRS("EPSG:21781")
    direct = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x0, y0 = direct.transform(LON_B, LAT_B)

    def plane(dx, dy):
        return 560.0 + 0.05 * dx + 0.03 * dy

    heights, t, _ = grid(crs, LON_B, LAT_B, 9000.0, 25.0, plane)
    azs = np.array([10.0, 100.0, 190.0, 280.0, 45.0])
    deps = np.radians([3.0, 4.0, 6.0, 5.0, 2.5])
    dirs = np.array([ray(a, d) for a, d in zip(azs, deps, strict=True)])
    return crs, direct, (x0, y0), plane, heights, t, azs, deps, dirs


def test_lv03_dem_goes_through_the_datum_shift():
    """EPSG:21781 (CH1903, ~100 m from WGS84): hits follow pyproj's datum-shifted transform."""
    crs, direct, (x0, y0), plane, heights, t, azs, deps, dirs = _lv03_case()
    h_cam = 900.0
    naive = pyproj.Transformer.from_crs("EPSG:4326", pyproj.CRS(LV03_PROJ), always_xy=True)
    assert "Ballpark" in naive.description and "CH1903 to WGS 84" in direct.description

    def terrain(tr):
        def at(lo, la):
            x, y = tr.transform(lo, la)
            return plane(x - x0, y - y0)

        return at

    want = _expected_hits(LON_B, LAT_B, h_cam, azs, deps, terrain(direct))
    want_naive = _expected_hits(LON_B, LAT_B, h_cam, azs, deps, terrain(naive))
    res = ecef_ray_hits(heights, t, crs, LAT_B, LON_B, h_cam, dirs)
    assert (res["status"] == "located").all()
    assert np.abs(res["ground_distance_m"] - want).max() < 0.02
    assert np.abs(res["ground_distance_m"] - want_naive).min() > 5.0
    x, y = direct.transform(res["lon"], res["lat"])
    assert np.abs(res["x"] - x).max() < 1e-6 and np.abs(res["y"] - y).max() < 1e-6
    xn, yn = naive.transform(res["lon"], res["lat"])
    assert np.hypot(res["x"] - xn, res["y"] - yn).min() > 100.0
    assert np.allclose(res["height"], plane(res["x"] - x0, res["y"] - y0), atol=1e-4)
    assert on_ray_m(res, LAT_B, LON_B, h_cam, dirs).max() < 1e-3


def test_bound_crs_and_pipeline_override():
    """A towgs84 BoundCRS gives the same hits; an explicit to_dem pipeline wins over dem_crs."""
    crs, direct, _, _, heights, t, _, _, dirs = _lv03_case()
    h_cam = 900.0
    base = ecef_ray_hits(heights, t, crs, LAT_B, LON_B, h_cam, dirs)
    bound = pyproj.CRS(LV03_PROJ.replace("+units", TOWGS84_CH + " +units"))
    assert bound.is_bound
    res = ecef_ray_hits(heights, t, bound, LAT_B, LON_B, h_cam, dirs)
    assert np.abs(res["x"] - base["x"]).max() < 1e-6
    assert np.abs(res["ground_distance_m"] - base["ground_distance_m"]).max() < 1e-5
    # a pipeline with another Helmert (x shifted by 15 m) overrides dem_crs
    pipe = pyproj.Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        "+step +proj=push +v_3 +step +proj=cart +ellps=WGS84 "
        "+step +proj=helmert +x=-659.374 +y=-15.056 +z=-405.346 "
        "+step +inv +proj=cart +ellps=bessel +step +proj=pop +v_3 "
        "+step " + LV03_PROJ.replace("+type=crs", "")
    )
    res = ecef_ray_hits(heights, t, crs, LAT_B, LON_B, h_cam, dirs, to_dem=pipe)
    assert (res["status"] == "located").all()
    x, y = pipe.transform(res["lon"], res["lat"])
    assert np.abs(res["x"] - x).max() < 1e-6 and np.abs(res["y"] - y).max() < 1e-6
    xd, yd = direct.transform(res["lon"], res["lat"])
    assert np.hypot(res["x"] - xd, res["y"] - yd).min() > 5.0
    # with the point's ellipsoidal height the 3-D Helmert moves x/y by ~2.5 cm per km
    res3 = ecef_ray_hits(heights, t, crs, LAT_B, LON_B, h_cam, dirs, to_dem_with_height=True)
    shift = np.hypot(res3["x"] - base["x"], res3["y"] - base["y"])
    assert 0.003 < shift.max() < 0.05


# --- statuses ---------------------------------------------------------------------------


def test_statuses():
    """sky past max range or climbing out, out_of_dem at the edge or no-data, min range."""
    crs = pyproj.CRS("EPSG:32650")
    heights, t, _ = grid(crs, LON_G, LAT_G, 3000.0, 20.0, lambda dx, dy: 0 * dx + 50.0)
    heights[150:, 160:170] = np.nan  # a no-data strip east of the camera, south of it

    def aim(az, d):
        return ray(az, depression_for(d, 100.0, radius_of_curvature(LAT_G, az), 50.0))

    dirs = np.array(
        [
            ray(0.0, -0.01),  # rising: sky long before the edge
            aim(0.0, 2500.0),  # hit at 2.5 km, edge at 3
            aim(0.0, 4000.0),  # would hit at 4 km
            aim(180.0, 1500.0),  # hit at 1.5 km
            aim(135.0, 2000.0),  # crosses no-data first
        ]
    )
    res = ecef_ray_hits(heights, t, crs, LAT_G, LON_G, 100.0, dirs, max_range_m=2000.0)
    assert list(res["status"]) == ["sky", "sky", "sky", "located", "out_of_dem"]
    assert abs(res["ground_distance_m"][3] - 1500.0) < 0.01
    assert res["no_data"].tolist() == [False, False, False, False, True]
    res = ecef_ray_hits(heights, t, crs, LAT_G, LON_G, 100.0, dirs, max_range_m=20_000.0)
    assert list(res["status"]) == ["sky", "located", "out_of_dem", "located", "out_of_dem"]
    assert abs(res["ground_distance_m"][1] - 2500.0) < 0.01
    assert not res["no_data"][2] and 2990 < res["exit_distance_m"][2] < 3010
    assert np.isnan(res["x"][[0, 2, 4]]).all()
    # a camera under the terrain is located at the minimum range, like the app's caster
    res = ecef_ray_hits(heights, t, crs, LAT_G, LON_G, 40.0, dirs[:1], min_range_m=2.0)
    assert res["status"][0] == "located" and abs(res["ground_distance_m"][0] - 2.0) < 1e-3


# --- speed ------------------------------------------------------------------------------


def test_200_rays_over_a_10_km_scene():
    """200 rays on a 10 m, 10 km hilly DEM: fast, on the ray, on the terrain, first hit."""
    crs = pyproj.CRS("EPSG:32650")

    def hills(dx, dy):
        return 100 + 60 * np.sin(dx / 900) * np.cos(dy / 1300) + 0.01 * dx

    heights, t, _ = grid(crs, LON_G, LAT_G, 5000.0, 10.0, hills)
    rng = np.random.default_rng(1)
    az = rng.uniform(0, 360, 200)
    dep = np.radians(rng.uniform(0.3, 6.0, 200))
    dirs = np.array([ray(a, d) for a, d in zip(az, dep, strict=True)])
    t0 = time.perf_counter()
    res = ecef_ray_hits(heights, t, crs, LAT_G, LON_G, 350.0, dirs)
    elapsed = time.perf_counter() - t0
    assert elapsed < 15.0  # measured ~1 s; the target is 10 s
    loc = res["status"] == "located"
    assert 100 < loc.sum() < 200 and set(res["status"]) == {"located", "out_of_dem"}
    assert np.abs(res["h_ellps"][loc] - res["height"][loc]).max() < 1e-4
    assert on_ray_m(res, LAT_G, LON_G, 350.0, dirs)[loc].max() < 1e-3
    # no earlier crossing: resample the located rays every 0.5 m with scipy's bilinear
    to_utm = pyproj.Transformer.from_crs("EPSG:4978", crs, always_xy=True)
    inv = ~t
    cam = geodetic_to_ecef(LON_G, LAT_G, 350.0)[0]
    d = enu_to_ecef_dirs(LAT_G, LON_G, dirs[loc])
    to_geo = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    for i in range(0, loc.sum(), 10):
        s = np.arange(2.0, res["range_m"][loc][i] - 0.01, 0.5)
        p = cam + s[:, None] * d[i]
        x, y, _ = to_utm.transform(p[:, 0], p[:, 1], p[:, 2])
        _, _, h = to_geo.transform(p[:, 0], p[:, 1], p[:, 2])
        c, rr = inv * (x, y)
        terr = map_coordinates(heights.astype(np.float64), [rr - 0.5, c - 0.5], order=1)
        assert (h - terr > 0).all()
