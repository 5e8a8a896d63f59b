"""The frame on the map: Web Mercator against pyproj, the extent, the drape of a demo frame
against the renderer's own ground colours, and ground hidden behind a ridge."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pyproj import Transformer
from scipy.ndimage import map_coordinates

from app.demo.render import SKY_LOW, World, background, view, world_for
from app.demo.scenario import CAMERAS, utm
from app.geo import ortho
from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.errors import GeoError
from app.geo.georef import ground_enu, project
from app.geo.overlay import footprint
from app.geo.raycast import BELOW_TERRAIN, LOCATED
from tests.geo.helpers import site_for, synthetic_grid

TO_MERC = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
FROM_MERC = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)


def test_spherical_mercator_is_epsg_3857() -> None:
    rng = np.random.default_rng(0)
    lon, lat = rng.uniform(-180, 180, 5000), rng.uniform(-85, 85, 5000)
    x, y = ortho.lonlat_to_mercator(lon, lat)
    px, py = TO_MERC.transform(lon, lat)
    assert np.abs(x - px).max() < 1e-6 and np.abs(y - py).max() < 1e-6
    blon, blat = ortho.mercator_to_lonlat(px, py)
    qlon, qlat = FROM_MERC.transform(px, py)
    assert np.abs(blon - qlon).max() < 1e-10 and np.abs(blat - qlat).max() < 1e-10
    assert ortho.ground_resolution(0) == pytest.approx(156543.03392804097, rel=1e-12)


def test_extent_snaps_to_the_zoom_grid_and_is_capped() -> None:
    ring = [[114.92, 25.82], [114.95, 25.82], [114.94, 25.845], [114.92, 25.82]]
    poly = {"type": "Polygon", "coordinates": [ring]}
    ext = ortho.extent_for(poly, zoom=16)
    res = ortho.ground_resolution(16)
    assert (ext.east - ext.west) / ext.width == pytest.approx(res, rel=1e-9)
    assert (ext.north - ext.south) / ext.height == pytest.approx(res, rel=1e-9)
    assert ext.west / res == pytest.approx(round(ext.west / res), abs=1e-6)  # on the tile grid
    s, w, n, e = ext.bounds()
    assert w <= 114.92 and e >= 114.95 and s <= 25.82 and n >= 25.845
    assert e - 114.95 < 2 * res / 111_000 and 114.92 - w < 2 * res / 111_000
    big = ortho.extent_for(poly, zoom=21)  # 0.07 m pixels: capped at 2048 a side, square
    assert max(big.width, big.height) == ortho.MAX_SIDE
    assert (big.east - big.west) / big.width == pytest.approx(
        (big.north - big.south) / big.height, rel=1e-9
    )
    sized = ortho.extent_for(poly, size=300)
    assert max(sized.width, sized.height) == 300
    with pytest.raises(GeoError):
        ortho.extent_for({"type": "Polygon", "coordinates": []}, zoom=15)


@pytest.fixture(scope="module")
def world() -> World:
    """The demo world (a few seconds)."""
    return world_for()


def _truth(world: World, spec_e: float, spec_n: float, ext: ortho.Extent) -> np.ndarray:
    """The renderer's colour of each map pixel's ground point, from the world's arrays
    (pyproj EPSG:3857 -> WGS84 -> UTM, then the grid's own affine transform)."""
    res = (ext.east - ext.west) / ext.width
    xx, yy = np.meshgrid(
        ext.west + (np.arange(ext.width) + 0.5) * res,
        ext.north - (np.arange(ext.height) + 0.5) * res,
    )
    lon, lat = FROM_MERC.transform(xx.ravel(), yy.ravel())
    ux, uy = Transformer.from_crs("EPSG:4326", world.grid.crs, always_xy=True).transform(lon, lat)
    inv = ~world.grid.transform
    col = inv.a * ux + inv.b * uy + inv.c - 0.5  # cell centres at integers
    row = inv.d * ux + inv.e * uy + inv.f - 0.5
    at = np.vstack([row, col])

    def sample(a: np.ndarray) -> np.ndarray:
        return map_coordinates(a, at, order=1, mode="nearest")

    light = 0.35 + 0.65 * sample(world.normal_z)
    tone = sample(world.texture)[:, None]
    grass = np.array([70.0, 130.0, 95.0]) * (0.85 + 0.3 * tone)
    rock = np.array([120.0, 150.0, 175.0]) * (0.9 + 0.2 * tone)
    base = np.where((sample(world.pit) > 0.5)[:, None], rock, grass)
    cx, cy = utm(spec_e, spec_n)
    haze = (1 - np.exp(-np.hypot(ux - cx, uy - cy) / 7000.0))[:, None]
    out = base * light[:, None] * (1 - haze) + SKY_LOW * haze
    return np.clip(out, 0, 255).reshape(ext.height, ext.width, 3)


def _dft_size(n: int) -> int:
    """The largest even FFT-friendly size up to n: OpenCV's phaseCorrelate reports a 0.5 px
    shift of an image against itself when its size is odd or gets padded."""
    k = n - n % 2
    while cv2.getOptimalDFTSize(k) != k:
        k -= 2
    return k


def _offset(truth: np.ndarray, draped: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """Phase correlation shift of the drape against the truth over the valid region."""
    h, w = _dft_size(valid.shape[0]), _dft_size(valid.shape[1])
    grey = []
    for img in (truth, draped):
        g = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_BGR2GRAY)[:h, :w]
        g[~valid[:h, :w]] = g[valid[:h, :w]].mean()
        grey.append(g)
    (dx, dy), _ = cv2.phaseCorrelate(*grey, cv2.createHanningWindow((w, h), cv2.CV_32F))
    return dx, dy


@pytest.mark.parametrize("camera", [0, 1])
def test_drape_matches_the_renderers_ground_colours(world: World, camera: int) -> None:
    """A full-resolution demo frame draped at zoom 15 (2.2 m pixels): each shown pixel has
    the colour the renderer gives its ground point, with no shift, and is one the camera
    sees (the exact per-point occlusion of georef.project agrees)."""
    spec = CAMERAS[camera]
    v = view(world, spec, spec.presets[0])
    frame = background(world, v, scale=1)  # every pixel cast: no half-resolution blur
    ext = ortho.extent_for(footprint(v.site, v.model), zoom=15)
    smap = ortho.sampling_map(v.site, v.model, ext)
    out = ortho.drape(frame, smap)
    valid = out[..., 3] == 255
    assert set(np.unique(out[..., 3])) == {0, 255} and valid.sum() > 30_000
    truth = _truth(world, spec.e, spec.n, ext)
    err = np.abs(out[..., :3].astype(float) - truth)[valid].max(axis=1)
    dx, dy = _offset(truth, out[..., :3].astype(float), valid)
    print(
        f"camera {camera}: {valid.sum()} px, colour error median {np.median(err):.2f} DN, "
        f"p95 {np.percentile(err, 95):.2f}, offset ({dx:.3f}, {dy:.3f}) px"
    )
    assert np.median(err) < 2.0 and np.percentile(err, 95) < 6.0
    # measured 0.02 px (Tower A) and 0.22 px (Tower B: grazing ground, where linear sampling
    # between frame pixels many metres apart along the range leans one way)
    assert math.hypot(dx, dy) < 0.5
    # occlusion: a sample of the map against the per-point cast of georef.project
    rng = np.random.default_rng(camera)
    rows, cols = rng.integers(0, ext.height, 20_000), rng.integers(0, ext.width, 20_000)
    lon, lat = FROM_MERC.transform(ext.x_at(cols), ext.y_at(rows))
    pr = project(v.site, v.model, np.asarray(lon), np.asarray(lat))
    e, n = v.site.frame.lonlat_to_enu(lon, lat)
    near = pr.in_frame & (np.hypot(e, n) <= v.site.max_range_m)
    seen, hidden = near & pr.visible, near & ~pr.visible
    shown = valid[rows, cols]
    assert hidden.sum() > 500  # the pit's near wall, the far side of hills
    assert shown[seen].all()  # nothing seen is left out
    print(f"  {seen.sum()} seen, {hidden.sum()} hidden, {shown[hidden].mean():.1%} of these shown")
    assert shown[hidden].mean() < 0.05  # (our tolerance is twice project's)
    # with our tolerance, a ray per point decides exactly as the depth image + rays did
    enu, _ = ground_enu(v.site, np.asarray(lon)[seen | hidden], np.asarray(lat)[seen | hidden])
    r = np.linalg.norm(enu, axis=1)
    tol = np.maximum(1.5 * v.site.terrain.cell_m, 0.003 * r)
    res = v.site.cast(enu / r[:, None], np.hypot(enu[:, 0], enu[:, 1]) * (1 - tol / r))
    exact = ~np.isin(res.status, (LOCATED, BELOW_TERRAIN))
    assert (exact == shown[seen | hidden]).all()


def test_ground_behind_a_ridge_is_transparent() -> None:
    """Flat ground with a 40 m wall-like ridge 1 km north of a camera 100 m up: from 1 km to
    about 1.67 km the ground lies in the ridge's shadow, then it is seen again."""
    lon0, lat0 = 10.0, 46.0
    cell = 10.0

    def heights(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        y0 = y[len(y) // 2, 0]  # the camera's row
        return np.where(np.abs(y - y0 - 1000.0) <= 15.0, 40.0, 0.0)

    grid = synthetic_grid(lon0, lat0, 6000.0, cell, heights)
    site = site_for(grid, lon0, lat0, 100.0, max_range=2500.0)
    model = CameraModel.at_ptz(
        Intrinsics.linear(900.0, 900.0, 639.5, 359.5), Mount(), 0.0, -5.0, 1.0, 1280, 720
    )
    ext = ortho.extent_for(footprint(site, model), zoom=15)
    smap = ortho.sampling_map(site, model, ext)
    # built in bands of rows (7 rows, the last one short) or in one piece: the same maps
    one = ortho.sampling_map(site, model, ext, band_px=ext.width * ext.height)
    banded = ortho.sampling_map(site, model, ext, band_px=ext.width * 7 + 3)
    assert ext.height % 7 and ext.height > 70 and one.counts == banded.counts == smap.counts
    assert np.array_equal(one.map1, banded.map1) and np.array_equal(one.map2, banded.map2)
    out = ortho.drape(np.full((720, 1280, 3), 200, np.uint8), smap)
    alpha = out[..., 3]
    # distance north of the camera of each map row, along the camera's meridian column
    x_cam = TO_MERC.transform(lon0, lat0)[0]
    col = int(np.argmin(np.abs(ext.x_at(np.arange(ext.width)) - x_cam)))
    rows = np.arange(ext.height)
    lon, lat = FROM_MERC.transform(ext.x_at(np.full(ext.height, col)), ext.y_at(rows))
    _, north = site.frame.lonlat_to_enu(lon, lat)
    a = alpha[:, col]
    shadow_end = 1015.0 * 100.0 / 60.0  # where the ray over the ridge's far edge meets the ground
    near = (north > 300) & (north < 960)
    hidden = (north > 1040) & (north < shadow_end - 40)
    beyond = (north > shadow_end + 40) & (north < 2400)
    assert near.sum() > 50 and hidden.sum() > 50 and beyond.sum() > 50
    assert (a[near] == 255).all() and (a[hidden] == 0).all() and (a[beyond] == 255).all()
    assert (alpha[:, :] == 0).mean() > 0.3  # the sky and the sides of the wedge
