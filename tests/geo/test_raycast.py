"""Ray casting: analytic terrain, earth curvature, real DEMs, reference march, convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.dem import prepare_dem
from app.geo.georef import locate, project
from app.geo.local import EARTH_RADIUS_M, ground_scale
from app.geo.raycast import (
    BELOW_TERRAIN,
    LOCATED,
    NO_DATA,
    OUT_OF_DEM,
    SKY,
    STATUS_NAMES,
    cast_rays,
)
from tests.conftest import DEMS
from tests.geo.helpers import site_for, synthetic_grid
from tests.reference.raymarch import march_numpy, march_reference

LON, LAT = 114.3, 25.8


def _dirs(az_deg: np.ndarray, el_deg: np.ndarray) -> np.ndarray:
    """ENU unit vectors."""
    az, el = np.radians(az_deg), np.radians(el_deg)
    return np.column_stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])


def _exact(site, fn, d: np.ndarray, hc: float) -> float:  # type: ignore[no-untyped-def]
    """Root of terrain − ray height along one ray with the exact pyproj mapping (k = 1)."""
    hn = math.hypot(d[0], d[1])
    ue, un, s = d[0] / hn, d[1] / hn, d[2] / hn

    def f(dd: float) -> float:
        g = dd * ground_scale(hc + s * dd)  # the ground under the ray point
        x, y = site.frame.to_dem.transform(g * ue, g * un)
        return float(fn(np.array(x), np.array(y))) - (hc + s * dd)

    ds = np.arange(3.0, 9000.0, 0.5)
    g = ds * ground_scale(hc + s * ds)
    x, y = site.frame.to_dem.transform(g * ue, g * un)
    fs = fn(np.asarray(x), np.asarray(y)) - (hc + s * ds)
    i = int(np.argmax(fs >= 0))  # first sample at or under the terrain
    return brentq(f, ds[i - 1], ds[i], xtol=1e-9)


def _terraces(x0: float):  # type: ignore[no-untyped-def]
    """A pit with 10 m benches: piecewise linear in x with breaks on grid lines."""

    def fn(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r = np.abs(x - (x0 + 2010.0))  # breaks fall on cell centres (x0 + 10 + 20 m)
        level = np.clip(np.floor(r / 100.0), 0, 5)
        frac = np.clip((r - level * 100.0) / 20.0, 0, 1)  # 20 m wall, 80 m bench
        return 50.0 + 10.0 * (level + frac) + 0 * y

    return fn


@pytest.mark.parametrize("shape", ["plane", "tilted", "pit"])
def test_analytic_terrain_hits_exactly(shape: str) -> None:
    from app.geo.crs import WGS84, transformer, utm_crs_for

    crs = utm_crs_for(LON, LAT)
    x0, y0 = transformer(WGS84, crs).transform(LON, LAT)
    fns = {
        "plane": lambda x, y: 100.0 + 0 * x,
        "tilted": lambda x, y: 100.0 + 0.08 * (x - x0) - 0.05 * (y - y0),
        "pit": _terraces(x0),
    }
    fn = fns[shape]
    grid = synthetic_grid(LON, LAT, 12_000, 20.0, fn)
    hc = 1200.0 if shape != "pit" else 400.0
    site = site_for(grid, LON, LAT, hc, k=1.0)  # k = 1: no curvature, a closed-form line
    rng = np.random.default_rng(3)
    az = rng.uniform(0, 360, 300) if shape != "pit" else rng.uniform(60, 120, 300)
    el = rng.uniform(-40, -15, 300) if shape != "pit" else rng.uniform(-30, -6, 300)
    d = _dirs(az, el)
    res = cast_rays(site.terrain, site.frame, hc, d, 1.0, 2.0, 9000.0)
    assert (res.status == LOCATED).all()
    exact = np.array([_exact(site, fn, di, hc) for di in d])
    assert np.abs(res.distance - exact).max() < 0.05


def test_first_hit_not_a_farther_ridge() -> None:
    from app.geo.crs import WGS84, transformer, utm_crs_for

    crs = utm_crs_for(LON, LAT)
    x0, _ = transformer(WGS84, crs).transform(LON, LAT)

    # two thin ridges 30 m high at 1000 m and 2000 m east; the first must be found
    def fn(x, y):
        return 100.0 + 30.0 * (np.abs(x - x0 - 1000) < 15) + 60.0 * (np.abs(x - x0 - 2000) < 15)

    grid = synthetic_grid(LON, LAT, 8000, 10.0, fn)
    site = site_for(grid, LON, LAT, 140.0, k=1.0)
    el = -np.degrees(np.arctan((140 - 128) / 1000.0))  # grazes the first ridge top
    res = cast_rays(site.terrain, site.frame, 140.0, _dirs(np.array([90.0]), np.array([el])), 1.0)
    assert res.status[0] == LOCATED and 980 < res.distance[0] < 1010


def test_curvature_matches_sphere_geometry() -> None:
    grid = synthetic_grid(LON, LAT, 80_000, 100.0, lambda x, y: 0.0 * x)
    k, h = 0.13, 100.0
    site = site_for(grid, LON, LAT, h, k=k, max_range=39_000)
    r_eff = EARTH_RADIUS_M / (1 - k)
    horizon = math.degrees(math.acos(r_eff / (r_eff + h)))
    els = -horizon * np.array([1.05, 1.2, 1.5, 2.0, 4.0])
    res = cast_rays(site.terrain, site.frame, h, _dirs(np.zeros(5), els), k, 2.0, 39_000)
    assert (res.status == LOCATED).all()
    for el, got in zip(els, res.distance, strict=True):
        # straight ray from (0, R + h) at depression el meets the circle of radius R_eff
        a = math.radians(-el)
        dx, dy = math.cos(a), -math.sin(a)
        b = 2 * (r_eff + h) * dy
        c = (r_eff + h) ** 2 - r_eff**2
        t = (-b - math.sqrt(b * b - 4 * c)) / 2
        px, py = t * dx, r_eff + h + t * dy
        arc = r_eff * math.atan2(px, py)
        assert got == pytest.approx(arc, rel=0.01)
    flat = cast_rays(
        site.terrain, site.frame, h, _dirs(np.zeros(1), np.array([-horizon * 0.9])), k, 2.0, 39_000
    )
    assert flat.status[0] == SKY  # above the horizon the ray never comes down


def test_statuses_sky_out_of_dem_no_data() -> None:
    fn = lambda x, y: np.where(np.hypot(x - x.mean(), y - y.mean()) < 1500, 100.0, np.nan)  # noqa: E731
    grid = synthetic_grid(LON, LAT, 6000, 20.0, fn)
    site = site_for(grid, LON, LAT, 300.0)
    d = _dirs(np.array([0.0, 0.0, 90.0]), np.array([10.0, -30.0, -2.0]))
    res = cast_rays(site.terrain, site.frame, 300.0, d)
    assert res.status[0] == SKY and res.status[1] == LOCATED and res.status[2] == NO_DATA
    grid2 = synthetic_grid(LON, LAT, 6000, 20.0, lambda x, y: 100.0 + 0 * x)
    site2 = site_for(grid2, LON, LAT, 300.0)
    res2 = cast_rays(site2.terrain, site2.frame, 300.0, _dirs(np.array([45.0]), np.array([-2.0])))
    assert res2.status[0] == OUT_OF_DEM


def test_camera_below_the_terrain_is_not_located() -> None:
    """A camera under a plane: every ray starts inside the terrain, so none is "located"
    (it used to be, at the 2 m minimum range); one above it locates as before, also at a
    long minimum range that starts under the ground."""
    grid = synthetic_grid(LON, LAT, 6000, 20.0, lambda x, y: 100.0 + 0 * x)
    site = site_for(grid, LON, LAT, 90.0)
    d = _dirs(np.array([0.0, 90.0, 200.0, 300.0]), np.array([-30.0, -1.0, 0.0, 20.0]))
    res = cast_rays(site.terrain, site.frame, 90.0, d)
    assert STATUS_NAMES[BELOW_TERRAIN] == "below_terrain"
    assert (res.status == BELOW_TERRAIN).all(), res.status
    assert np.isnan(res.ground).all()
    for march in (march_reference, march_numpy):
        st, _ = march(site.terrain, site.frame, 90.0, d)
        assert (st == BELOW_TERRAIN).all(), (march.__name__, st)
    loc = locate(site, _wide_camera(0.0, -20.0), np.array([[960.0, 900.0]]))
    assert loc.status == ["below_terrain"] and np.isnan(loc.lat).all()
    above = cast_rays(site.terrain, site.frame, 103.0, d[:1])
    assert above.status[0] == LOCATED and above.distance[0] == pytest.approx(
        3.0 / math.tan(math.radians(30.0)), rel=1e-3
    )
    for march in (march_reference, march_numpy):
        st, dist = march(site.terrain, site.frame, 103.0, d[:1])
        assert st[0] == LOCATED and dist[0] == pytest.approx(above.distance[0], abs=0.05)
    # a camera above the ground whose ray meets it inside a long minimum range: a hit there
    far = cast_rays(site.terrain, site.frame, 103.0, d[:1], min_range_m=200.0)
    assert far.status[0] == LOCATED and far.distance[0] == pytest.approx(200.0)
    for march in (march_reference, march_numpy):
        st, dist = march(site.terrain, site.frame, 103.0, d[:1], min_range=200.0)
        assert st[0] == LOCATED and dist[0] == pytest.approx(200.0)


def _wide_camera(pan: float, tilt: float) -> CameraModel:
    """A wide-angle 1920x1080 camera."""
    return CameraModel.at_ptz(
        Intrinsics.linear(700, 700, 959.5, 539.5, (-0.05, 0.01, 0, 0, 0)),
        Mount(),
        pan,
        tilt,
        1.0,
        1920,
        1080,
    )


@pytest.mark.parametrize(
    ("name", "nodata", "lon", "lat", "mast"),
    [
        ("aletsch_aster_25m_epsg21781.tif", 0, 8.05, 46.43, 30.0),
        ("zion_srtm_90m_epsg4326.tif", None, -113.03, 37.25, 30.0),
        ("small_30m_utm17s.tif", None, -78.2995, -9.6365, 40.0),
    ],
)
def test_real_dem_round_trip(
    name: str, nodata: float | None, lon: float, lat: float, mast: float
) -> None:
    grid = prepare_dem((DEMS / name).read_bytes(), nodata).grid
    from app.geo.crs import WGS84, transformer

    x, y = transformer(WGS84, grid.crs).transform(lon, lat)
    hc = float(grid.sample(np.array([x]), np.array([y]))[0]) + mast
    site = site_for(grid, lon, lat, hc)
    cell = float(abs(grid.transform.a))
    rng = np.random.default_rng(7)
    errors = []
    for pan in (0.0, 90.0, 180.0, 270.0):
        cam = _wide_camera(pan, -12.0)
        uv = np.column_stack([rng.uniform(0, 1919, 7000), rng.uniform(0, 1079, 7000)])
        loc = locate(site, cam, uv, with_uncertainty=False)
        ok = (np.array(loc.status) == "located") & ~loc.grazing & (loc.distance_m > 50)
        # ground truth: the located ground points, projected back must land on their pixel
        # and, cast again, on themselves
        pr = project(site, cam, loc.lon[ok], loc.lat[ok], loc.height[ok])
        assert np.nanmedian(np.abs(pr.uv - uv[ok])) < 0.01
        again = locate(site, cam, pr.uv, with_uncertainty=False)
        de = np.hypot(again.east - loc.east[ok], again.north - loc.north[ok])
        errors.append(de[np.isfinite(de)] / cell)
        assert pr.visible.mean() > 0.97
    err = np.concatenate(errors)
    assert len(err) > 10_000
    assert np.median(err) < 0.01 and np.percentile(err, 99) < 0.1


def test_agrees_with_fine_reference_march_on_aletsch() -> None:
    grid = prepare_dem((DEMS / "aletsch_aster_25m_epsg21781.tif").read_bytes(), 0).grid
    from app.geo.crs import WGS84, transformer

    lon, lat = 8.05, 46.43
    x, y = transformer(WGS84, grid.crs).transform(lon, lat)
    hc = float(grid.sample(np.array([x]), np.array([y]))[0]) + 30
    site = site_for(grid, lon, lat, hc)
    rng = np.random.default_rng(11)
    d = _dirs(rng.uniform(0, 360, 3000), rng.uniform(-20, 2, 3000))
    res = cast_rays(site.terrain, site.frame, hc, d)
    st, dist = march_reference(site.terrain, site.frame, hc, d, step_cells=0.02)
    assert (res.status == st).mean() > 0.999
    both = (res.status == LOCATED) & (st == LOCATED)
    diff = np.abs(res.distance - dist)[both]
    # a fixed-step march can step over a thin nick the exact caster finds: check those finely
    suspects = np.nonzero(both)[0][diff > 0.5]
    if len(suspects):
        _, d2 = march_reference(site.terrain, site.frame, hc, d[suspects], step_cells=0.001)
        assert np.abs(d2 - res.distance[suspects]).max() < 0.5
    assert (res.distance[both] <= dist[both] + 0.01).all()  # never a farther hit


def test_true_north_at_a_utm_zone_edge() -> None:
    lon, lat = -96.1, 32.5  # zone 14 (CM -99): meridian convergence about 1.6 degrees
    grid = synthetic_grid(lon, lat, 10_000, 10.0, lambda x, y: 100.0 + 0 * x)
    site = site_for(grid, lon, lat, 200.0)
    cam = CameraModel.at_ptz(
        Intrinsics.linear(2000, 2000, 959.5, 539.5), Mount(), 0.0, -5.0, 1.0, 1920, 1080
    )
    loc = locate(site, cam, np.array([[959.5, 539.5]]), with_uncertainty=False)
    assert loc.status[0] == "located" and loc.distance_m[0] > 1000
    from pyproj import Geod

    az, _, _ = Geod(ellps="WGS84").inv(lon, lat, loc.lon[0], loc.lat[0])
    assert abs(az) < 0.001  # true north, not grid north (which is 1.6 degrees off here)
