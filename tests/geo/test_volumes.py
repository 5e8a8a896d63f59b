"""Volumes between two synthetic surveys with a box-shaped excavation of known size
(the scene and its analytic truth: tests/geo/volume_scene.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pyproj import CRS, Transformer

from app.geo.volume_png import difference_png, picture_size
from app.geo.volumes import compute_volumes
from tests.geo.volume_scene import (
    BOX,
    DEPTH,
    UTM,
    areal_scale,
    below_floor_truth,
    dug,
    foreign_dem,
    licence_wgs84,
    terrain,
    utm_dem,
)


def test_grid_aligned_box_volumes_within_one_percent() -> None:
    before, after = utm_dem(terrain, 5.0), utm_dem(dug, 5.0)
    r = compute_volumes(before, after, licence_wgs84(), 200.0, [299.0], 0.5)
    half = 20 * 60 * DEPTH / areal_scale()
    assert r.inside.cut_m3 == pytest.approx(half, rel=0.01)
    assert r.outside.cut_m3 == pytest.approx(half, rel=0.01)
    assert r.inside.fill_m3 == 0 and r.outside.fill_m3 == 0
    assert r.inside.changed_area_m2 == pytest.approx(1200 / areal_scale(), rel=0.01)
    assert r.below_floor_cut_m3 == pytest.approx(below_floor_truth(299.0), rel=0.01)
    # the licence's ground area and the 200 m ring's (rounded corners), both geodesic-ish
    assert r.inside.area_m2 == pytest.approx(220 * 300 / areal_scale(), rel=1e-3)
    ring = (220 + 400) * (300 + 400) - 4 * 200**2 + np.pi * 200**2 - 220 * 300
    assert r.outside.area_m2 == pytest.approx(ring / areal_scale(), rel=2e-3)
    assert r.inside.median_dz_m == pytest.approx(0.0, abs=1e-4)
    assert r.grid.resolution_m == 5.0 and r.grid.factor == 1


def test_no_floor_means_no_below_floor_figure() -> None:
    before, after = utm_dem(terrain, 5.0), utm_dem(dug, 5.0)
    assert compute_volumes(before, after, licence_wgs84(), 100.0, [None]).below_floor_cut_m3 is None
    assert compute_volumes(before, after, licence_wgs84(), 100.0, None).below_floor_cut_m3 is None


@pytest.mark.parametrize("epsg", [4547, 32649])
def test_survey_in_another_crs_and_resolution_within_five_percent(epsg: int) -> None:
    before = utm_dem(terrain, 5.0)
    after = foreign_dem(dug, CRS.from_epsg(epsg), 1.0)
    r = compute_volumes(before, after, licence_wgs84(), 200.0, [299.0], 0.5)
    assert r.grid.crs == after.crs and r.grid.resolution_m == pytest.approx(1.0)
    half = 20 * 60 * DEPTH / areal_scale()
    assert r.inside.cut_m3 == pytest.approx(half, rel=0.05)
    assert r.outside.cut_m3 == pytest.approx(half, rel=0.05)
    assert r.inside.fill_m3 + r.outside.fill_m3 < 0.01 * half
    assert r.below_floor_cut_m3 == pytest.approx(below_floor_truth(299.0), rel=0.05)


def test_cell_cap_coarsens_by_a_whole_factor() -> None:
    before, after = utm_dem(terrain, 5.0), foreign_dem(dug, CRS.from_epsg(4547), 1.0)
    r = compute_volumes(before, after, licence_wgs84(), 200.0, None, 0.5, max_cells=100_000)
    assert r.grid.factor >= 2 and r.dz.size <= 100_000
    half = 20 * 60 * DEPTH / areal_scale()
    assert r.inside.cut_m3 + r.outside.cut_m3 == pytest.approx(2 * half, rel=0.05)


def test_difference_png_red_where_cut_and_bounds() -> None:
    before, after = utm_dem(terrain, 5.0), utm_dem(dug, 5.0)
    r = compute_volumes(before, after, licence_wgs84(), 200.0, None, 0.5)
    png, bounds, scale = difference_png(r, licence_wgs84())
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape[2] == 4
    assert (img.shape[1], img.shape[0]) == picture_size(bounds, 5.0, 2048)
    assert scale == pytest.approx(DEPTH, rel=1e-3)
    # bounds: the common grid's corners through pyproj directly
    t = r.grid.transform
    rows, cols = r.grid.shape
    lon, lat = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True).transform(
        [t.c, t.c + t.a * cols, t.c, t.c + t.a * cols],
        [t.f, t.f, t.f + t.e * rows, t.f + t.e * rows],
    )
    assert bounds == pytest.approx([min(lon), min(lat), max(lon), max(lat)], abs=2e-6)
    # the box centre (outside half) in picture pixels: linear in Web Mercator between bounds
    merc = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    to_wgs = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
    (mx0, mx1), (my0, my1) = merc.transform([bounds[0], bounds[2]], [bounds[1], bounds[3]])
    for bx in (BOX[0] + 4, BOX[1] - 4):  # away from the outline drawn on the licence edge
        px, py = merc.transform(*to_wgs.transform(bx, (BOX[2] + BOX[3]) / 2))
        u = int((px - mx0) / (mx1 - mx0) * img.shape[1])
        v = int((my1 - py) / (my1 - my0) * img.shape[0])
        b, g, red, a = img[v, u]
        assert red == 255 and b < 30 and g < 30 and a > 200, (bx, img[v, u])
    # unchanged ground is faint grey; the licence outline is drawn opaque black
    assert 0 < img[5, 5, 3] < 100
    assert (img[..., 3] == 255).any() and (img[img[..., 3] == 255][:, :3] < 60).all(axis=1).any()
