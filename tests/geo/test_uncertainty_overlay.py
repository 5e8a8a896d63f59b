"""Uncertainty ellipses against Monte Carlo; footprint; overlay occlusion by a ridge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.dem import prepare_dem
from app.geo.georef import Sigmas, locate
from app.geo.overlay import footprint, horizon, polygon_overlay, skyline
from tests.conftest import DEMS
from tests.geo.helpers import site_for, synthetic_grid


def test_ellipse_matches_monte_carlo_on_real_terrain() -> None:
    grid = prepare_dem((DEMS / "aletsch_aster_25m_epsg21781.tif").read_bytes(), 0).grid
    from app.geo.crs import WGS84, transformer

    # a high point (LV03 650 273 / 141 976); looking west the ground is 2-3 km away; the
    # height is that of the ridge 160 m north-east plus 30 m (the geometry this was tuned on)
    lon, lat = transformer(grid.crs, WGS84).transform(650_272.9, 141_975.6)
    hc = float(grid.sample(np.array([650_351.8]), np.array([142_115.7]))[0]) + 30
    intr = Intrinsics.linear(1800, 1800, 959.5, 539.5)
    cam = CameraModel.at_ptz(intr, Mount(), 270.0, -8.0, 1.0, 1920, 1080)
    site = site_for(grid, lon, lat, hc)
    sig = Sigmas(pixel_px=1.5, calibration_deg=0.03, dem_m=5.0)
    pix = np.array([[960.0, 700.0], [400.0, 900.0], [1500.0, 800.0]])
    loc = locate(site, cam, pix, sig)
    assert all(s == "located" for s in loc.status) and not loc.grazing.any()
    rng = np.random.default_rng(5)
    n = 2000
    for i in range(len(pix)):
        pts = []
        for _ in range(n):
            m = Mount(azimuth_offset_deg=rng.normal(0, sig.calibration_deg))
            cam_i = CameraModel.at_ptz(
                intr, m, 270.0, -8.0 + rng.normal(0, sig.calibration_deg), 1.0, 1920, 1080
            )
            uv = pix[i] + rng.normal(0, sig.pixel_px, 2)
            pts.append((cam_i, uv, rng.normal(0, sig.dem_m)))
        en = []
        for cam_i, uv, dh in pts:
            site_i = site.__class__(site.terrain, site.frame, hc - dh, site.refraction_k)
            li = locate(site_i, cam_i, uv[None], with_uncertainty=False)
            if li.status[0] == "located":
                en.append([li.east[0], li.north[0]])
        en = np.array(en)
        assert len(en) > 0.95 * n
        w = np.sqrt(np.linalg.eigvalsh(np.cov(en.T)))
        semi_major, semi_minor = loc.ellipse[i, 0], loc.ellipse[i, 1]
        assert semi_major == pytest.approx(w[1], rel=0.2)
        assert semi_minor == pytest.approx(w[0], rel=0.2)


def test_footprint_of_a_frame_that_sees_sky_is_bounded_by_max_range() -> None:
    grid = synthetic_grid(114.3, 25.8, 20_000, 20.0, lambda x, y: 100.0 + 0 * x)
    site = site_for(grid, 114.3, 25.8, 160.0, max_range=5000)
    cam = CameraModel.at_ptz(
        Intrinsics.linear(1000, 1000, 959.5, 539.5), Mount(), 90.0, -5.0, 1.0, 1920, 1080
    )
    fp = footprint(site, cam)
    ring = np.array(fp["coordinates"][0])
    assert fp["properties"]["located_fraction"] < 1.0
    from pyproj import Geod

    _, _, dist = Geod(ellps="WGS84").inv(
        np.full(len(ring), 114.3), np.full(len(ring), 25.8), ring[:, 0], ring[:, 1]
    )
    assert dist.max() == pytest.approx(5000, rel=1e-3)
    # the bottom corners look down 5 deg + half the vertical field of view, from 60 m up
    depression = 5.0 + math.degrees(math.atan(540.0 / 1000.0))
    bottom_centre = 60.0 / math.tan(math.radians(depression))
    assert bottom_centre * 0.98 < dist.min() < bottom_centre * 1.1


def test_ridge_hides_the_far_part_of_a_boundary() -> None:
    lon, lat = 114.3, 25.8
    from app.geo.crs import WGS84, transformer, utm_crs_for

    crs = utm_crs_for(lon, lat)
    x0, y0 = transformer(WGS84, crs).transform(lon, lat)

    def fn(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ridge = (np.abs(x - x0 - 1000) < 60) & (y < y0)  # a ridge only south of the view axis
        return 100.0 + 150.0 * ridge

    grid = synthetic_grid(lon, lat, 8000, 10.0, fn)
    site = site_for(grid, lon, lat, 150.0)
    cam = CameraModel.at_ptz(
        Intrinsics.linear(800, 800, 959.5, 539.5), Mount(), 90.0, -3.0, 1.0, 1920, 1080
    )
    to_ll = transformer(crs, WGS84)
    # a square 1500..2000 m east, straddling the view axis north-south
    sq = [
        (x0 + 1500, y0 - 300),
        (x0 + 2000, y0 - 300),
        (x0 + 2000, y0 + 300),
        (x0 + 1500, y0 + 300),
        (x0 + 1500, y0 - 300),
    ]
    ring = np.array([to_ll.transform(a, b) for a, b in sq])
    lines = polygon_overlay(site, cam, [ring], step_m=20.0)
    pts = np.array([p for ln in lines for p in ln["points"]])
    vis = np.array([v for ln in lines for v in ln["visible"]])
    assert len(pts) > 20
    # the camera looks east: south is to the right in the picture (u > cx)
    right, left = pts[:, 0] > 1000, pts[:, 0] < 900
    assert vis[left].mean() > 0.95
    assert vis[right].mean() < 0.05
    assert ((pts[:, 0] >= -0.5) & (pts[:, 0] <= 1919.5)).all()
    assert math.isfinite(pts.sum())


def test_horizon_is_the_level_line_and_moves_with_tilt_and_roll() -> None:
    intr = Intrinsics.linear(1500, 1500, 959.5, 539.5)
    for tilt, roll in ((-5.0, 0.0), (-8.0, 4.0), (3.0, -2.0)):
        cam = CameraModel.at_ptz(intr, Mount(roll_deg=roll), 40.0, tilt, 1.0, 1920, 1080)
        lines = horizon(cam)
        assert len(lines) == 1
        pts = np.array(lines[0]["points"])
        # every pixel on it looks exactly level, and it spans the frame from edge to edge
        assert np.abs(cam.pixels_to_rays(pts)[:, 2]).max() < 1e-3
        assert pts[:, 0].min() < 1 and pts[:, 0].max() > 1918
        # looking down puts the horizon above the centre row, looking up below it
        centre_v = np.interp(959.5, pts[:, 0], pts[:, 1])
        assert (centre_v < 539.5) == (tilt < 0)
        assert centre_v == pytest.approx(539.5 + 1500 * math.tan(math.radians(tilt)), abs=1.5)
    steep = CameraModel.at_ptz(intr, Mount(), 40.0, -60.0, 1.0, 1920, 1080)
    assert horizon(steep) == []  # out of frame


def test_skyline_separates_terrain_from_sky() -> None:
    grid = prepare_dem((DEMS / "aletsch_aster_25m_epsg21781.tif").read_bytes(), 0).grid
    from app.geo.crs import WGS84, transformer

    lon, lat = 8.0937, 46.4285
    x, y = transformer(WGS84, grid.crs).transform(lon, lat)
    hc = float(grid.sample(np.array([x]), np.array([y]))[0]) + 30
    cam = CameraModel.at_ptz(
        Intrinsics.linear(1800, 1800, 959.5, 539.5), Mount(), 270.0, 2.0, 1.0, 1920, 1080
    )
    site = site_for(grid, lon, lat, hc)
    line = skyline(site, cam)
    assert len(line) > 40
    from app.geo.raycast import LOCATED

    pts = np.array(line)
    above = site.cast(cam.pixels_to_rays(pts - np.array([0.0, 2.0]))).status
    below = site.cast(cam.pixels_to_rays(pts + np.array([0.0, 2.0]))).status
    assert (above != LOCATED).mean() > 0.95 and (below == LOCATED).mean() > 0.95
