"""Composition of a base DEM and survey patches in other CRSs, on GeoTIFFs written with
rasterio and imported as uploads are, checked against pyproj and a numpy bilinear."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine
from pyproj import CRS, Transformer

from app.geo.dem import DemGrid, prepare_dem
from app.geo.terrain_stack import blend_weight, compose, compose_with_sigma, plan
from tests.geotiff import float_tif

NODATA = -9999.0
BLEND = 3


def _tif(heights: np.ndarray, t: Affine, crs: str) -> bytes:
    """A float32 GeoTIFF with a nodata value."""
    return float_tif(heights, t, crs, NODATA)


def _bilinear(a: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Bilinear sample of a raster at fractional cell-centre (col, row); NaN off the grid."""
    rows, cols = a.shape
    out = np.full(col.shape, np.nan)
    ok = (col >= 0) & (row >= 0) & (col <= cols - 1) & (row <= rows - 1)
    c, r = col[ok], row[ok]
    c0 = np.clip(np.floor(c).astype(int), 0, cols - 2)
    r0 = np.clip(np.floor(r).astype(int), 0, rows - 2)
    fc, fr = c - c0, r - r0
    out[ok] = (
        a[r0, c0] * (1 - fc) * (1 - fr)
        + a[r0, c0 + 1] * fc * (1 - fr)
        + a[r0 + 1, c0] * (1 - fc) * fr
        + a[r0 + 1, c0 + 1] * fc * fr
    )
    return out


def _square(lon: float, lat: float, crs: str, half: float, cell: float) -> tuple[Affine, int]:
    """A north-up grid transform of `half` metres around a point, and its side in cells."""
    x, y = Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(lon, lat)
    n = int(2 * half / cell)
    return Affine(cell, 0, x - half, 0, -cell, y + half), n


def _scene(lon: float, lat: float, base_crs: str, patch_crs: str) -> dict:
    """A 10 m base over 3 km and a 2 m patch over 600 m with a 40 m pit and a no-data corner."""
    bt, bn = _square(lon, lat, base_crs, 1500.0, 10.0)
    cc, rr = np.meshgrid(np.arange(bn) + 0.5, np.arange(bn) + 0.5)
    bx, by = bt.c + bt.a * cc, bt.f + bt.e * rr
    base = 400 + 30 * np.sin((bx - bt.c) / 700) + 20 * np.cos((by - bt.f) / 500)
    pt, pn = _square(lon, lat, patch_crs, 300.0, 2.0)
    cc, rr = np.meshgrid(np.arange(pn) + 0.5, np.arange(pn) + 0.5)
    px, py = pt.c + pt.a * cc, pt.f + pt.e * rr
    r2 = ((px - pt.c - 300) ** 2 + (py - pt.f + 300) ** 2) / 200.0**2
    patch = 300 + 0.02 * (px - pt.c) - 40 * np.clip(1 - r2, 0, None)
    patch[:40, :40] = NODATA  # the drone's corner without data
    return {
        "base_raw": base,
        "base_t": bt,
        "patch_raw": np.where(patch == NODATA, np.nan, patch),
        "patch_t": pt,
        "base": prepare_dem(_tif(base, bt, base_crs)).grid,
        "patch": prepare_dem(_tif(patch, pt, patch_crs)).grid,
    }


CASES = [
    # China: WGS 84 / UTM 50N base, CGCS2000 3-degree Gauss-Kruger CM 114E drone survey
    (114.30, 30.00, "EPSG:32650", "EPSG:4547"),
    # across a zone boundary: UTM 50N base, UTM 49N patch
    (114.02, 30.00, "EPSG:32650", "EPSG:32649"),
    # Switzerland: UTM 32N base, CH1903 / LV03 patch (a Helmert datum shift, not a ballpark)
    (8.06, 46.43, "EPSG:32632", "EPSG:21781"),
]


@pytest.mark.parametrize(("lon", "lat", "base_crs", "patch_crs"), CASES)
def test_patch_in_another_crs_replaces_the_cells_it_covers(
    lon: float, lat: float, base_crs: str, patch_crs: str
) -> None:
    s = _scene(lon, lat, base_crs, patch_crs)
    base, patch = s["base"], s["patch"]
    out = compose(base, [patch], BLEND)
    assert out.crs == base.crs and out.link is base.link
    # the finest layer: 2 m patch cells (its scale in the base CRS differs by < 0.1 %)
    assert abs(out.transform.a) == pytest.approx(2.0, rel=2e-3)
    assert abs(out.transform.e) == pytest.approx(2.0, rel=2e-3)
    rows, cols = out.shape
    assert abs(out.transform.a) * cols == pytest.approx(3000.0, abs=1e-6)
    # every composite cell centre, carried to the patch CRS by pyproj directly
    t = out.transform
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    x, y = t.c + t.a * cc, t.f + t.e * rr
    px, py = Transformer.from_crs(base_crs, patch_crs, always_xy=True).transform(x, y)
    pt, pn = s["patch_t"], s["patch_raw"].shape[0]
    pcol, prow = (px - pt.c) / pt.a - 0.5, (py - pt.f) / pt.e - 0.5
    want_patch = _bilinear(s["patch_raw"], pcol, prow)
    bt = s["base_t"]
    want_base = _bilinear(s["base_raw"], (x - bt.c) / bt.a - 0.5, (y - bt.f) / bt.e - 0.5)
    got = out.heights
    m = BLEND + 3  # patch cells (~ composite cells) clear of its edge
    inside = (pcol > m) & (prow > m) & (pcol < pn - 1 - m) & (prow < pn - 1 - m)
    inside &= ~((pcol < 40 + m) & (prow < 40 + m))
    assert inside.sum() > 50_000
    assert np.abs(got[inside] - want_patch[inside]).max() < 1e-3
    # the pit is where pyproj puts it: its floor is 40 m under the patch's plane
    assert np.nanmin(got) == pytest.approx(np.nanmin(want_patch), abs=0.05)
    outside = (pcol < -2) | (prow < -2) | (pcol > pn + 1) | (prow > pn + 1)
    nodata = (pcol > 1) & (prow > 1) & (pcol < 38) & (prow < 38)  # the corner, off its edge
    interior = np.zeros_like(outside)
    interior[5:-5, 5:-5] = True  # the base's own edge is resampled by GDAL's edge rules
    for where in (outside & interior, nodata):
        assert where.sum() > 1000
        assert np.abs(got[where] - want_base[where]).max() < 1e-3
    # the blend: along the middle row, the patch's weight rises monotonically over the
    # edge cells from 0 (base) to 1 (patch)
    r = rows // 2
    w = (got[r] - want_base[r]) / (want_patch[r] - want_base[r])
    west = np.flatnonzero(np.isfinite(want_patch[r]))[0]
    assert np.abs(got[r, west - 3 : west] - want_base[r, west - 3 : west]).max() < 1e-3
    ramp = np.r_[0.0, w[west : west + BLEND + 3]]  # 0: the last cell off the patch
    assert np.all(np.diff(ramp) >= -1e-4), ramp
    assert ramp[-1] == pytest.approx(1.0, abs=1e-4)
    between = ramp[(ramp > 0.02) & (ramp < 0.98)]
    assert len(between) == BLEND, ramp


def test_newer_patch_lies_over_older_and_only_where_it_has_data() -> None:
    lon, lat = 114.30, 30.00
    s = _scene(lon, lat, "EPSG:32650", "EPSG:4547")
    base, old = s["base"], s["patch"]
    # a newer, smaller survey 100 m east of the centre: a flat bench at 250 m
    t, n = _square(lon + 0.001, lat, "EPSG:4547", 100.0, 2.0)
    new = prepare_dem(_tif(np.full((n, n), 250.0), t, "EPSG:4547")).grid
    out = compose(base, [old, new], BLEND)
    e, nn = Transformer.from_crs("EPSG:4326", "EPSG:32650", always_xy=True).transform(
        [lon + 0.001, lon - 0.0015], [lat, lat]
    )
    newer, older_only = out.sample(np.array(e), np.array(nn))
    assert newer == pytest.approx(250.0, abs=1e-3)
    want = old.sample(
        *Transformer.from_crs("EPSG:4326", "EPSG:4547", always_xy=True).transform(lon - 0.0015, lat)
    )
    assert older_only == pytest.approx(float(want[0]), abs=0.02)  # resampled twice
    # in the other order the older one covers the newer one's area
    assert compose(base, [new, old], BLEND).sample(e[0], nn[0])[0] != pytest.approx(250.0)


def test_patch_off_the_window_leaves_the_base_untouched() -> None:
    s = _scene(114.30, 30.00, "EPSG:32650", "EPSG:4547")
    t, n = _square(114.40, 30.00, "EPSG:4547", 100.0, 2.0)  # 10 km east
    far = prepare_dem(_tif(np.full((n, n), 1.0), t, "EPSG:4547")).grid
    p = plan(s["base"], [far])
    assert p.used == (False,) and not p.resampled
    assert compose(s["base"], [far]) is s["base"]


def test_cell_cap_coarsens_evenly() -> None:
    s = _scene(114.30, 30.00, "EPSG:32650", "EPSG:4547")
    p = plan(s["base"], [s["patch"]], max_cells=250_000)
    assert p.cells <= 250_000 and p.resampled
    assert p.cell_m == pytest.approx((6.0, 6.0), rel=0.01)


def test_blend_weight_rises_over_the_edge_cells() -> None:
    mask = np.zeros((30, 30), bool)
    mask[5:25, 5:25] = True
    w = blend_weight(mask, 3)
    assert w[15, 4] == 0.0
    assert list(w[15, 5:10]) == pytest.approx([0.25, 0.5, 0.75, 1.0, 1.0])
    assert (blend_weight(mask, 0) == mask).all()


def test_grid_keeps_base_datum_link() -> None:
    s = _scene(8.06, 46.43, "EPSG:32632", "EPSG:21781")
    out = compose(s["base"], [s["patch"]], BLEND)
    assert isinstance(out, DemGrid) and CRS.from_user_input(out.crs).to_epsg() == 32632
    assert out.link.definition == s["base"].link.definition


def _flat(lon: float, lat: float, crs: str, half: float, cell: float, h: float) -> np.ndarray:
    """A flat square of heights `h` around a point, and its transform (see `_square`)."""
    t, n = _square(lon, lat, crs, half, cell)
    return np.full((n, n), h), t


def test_a_no_data_hole_inside_a_patch_is_filled_from_the_patch_not_the_base() -> None:
    lon, lat = 114.30, 30.00
    bh, bt = _flat(lon, lat, "EPSG:32650", 1000.0, 10.0, 1000.0)
    base = prepare_dem(_tif(bh, bt, "EPSG:32650")).grid
    ph, pt = _flat(lon, lat, "EPSG:4547", 200.0, 2.0, 900.0)
    n = ph.shape[0]
    ph[n // 2 - 5 : n // 2 + 5, n // 2 - 5 : n // 2 + 5] = NODATA  # a 20 m hole in the middle
    patch = prepare_dem(_tif(ph, pt, "EPSG:4547")).grid
    assert np.isnan(patch.heights).sum() == 100
    out = compose(base, [patch], BLEND)
    # across the hole (and a 30 m disc around it), by pyproj: the patch's 900 m, not 1000 m
    e, nn = Transformer.from_crs("EPSG:4326", "EPSG:32650", always_xy=True).transform(lon, lat)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    for r in (0.0, 5.0, 10.0, 15.0, 30.0):
        got = out.sample(e + r * np.cos(ang), nn + r * np.sin(ang))
        assert np.abs(got - 900.0).max() < 1e-3, (r, got)
    # the outer edge still blends into the base
    got = out.sample(np.array([e - 200.0 - 20.0, e - 200.0 + 20.0]), np.array([nn, nn]))
    assert got == pytest.approx([1000.0, 900.0], abs=1e-3)


def test_per_cell_sigma_is_the_patch_s_on_it_and_the_base_s_off_it() -> None:
    lon, lat = 114.30, 30.00
    bh, bt = _flat(lon, lat, "EPSG:32650", 1000.0, 10.0, 1000.0)
    base = prepare_dem(_tif(bh, bt, "EPSG:32650")).grid
    ph, pt = _flat(lon, lat, "EPSG:32650", 200.0, 2.0, 900.0)
    patch = prepare_dem(_tif(ph, pt, "EPSG:32650")).grid
    out, sig = compose_with_sigma(base, [patch], [5.0, 0.1], BLEND)
    assert sig is not None and sig.shape == out.shape
    grid = DemGrid(sig, out.transform, out.crs, out.link)
    e, n = Transformer.from_crs("EPSG:4326", "EPSG:32650", always_xy=True).transform(lon, lat)
    got = grid.sample(np.array([e, e + 150.0, e + 400.0]), np.array([n, n, n]))
    assert got == pytest.approx([0.1, 0.1, 5.0], abs=1e-5)
    # the sigma blends like the heights: the same weight on every cell
    h = out.heights
    wh = (h - 1000.0) / (900.0 - 1000.0)
    ws = (sig - 5.0) / (0.1 - 5.0)
    assert np.abs(wh - ws).max() < 1e-4
    assert ((wh > 0.01) & (wh < 0.99)).any()
    assert compose_with_sigma(base, [], [5.0], BLEND) == (base, None)


def test_a_patch_hidden_under_a_newer_full_survey_is_skipped() -> None:
    lon, lat = 114.30, 30.00
    bh, bt = _flat(lon, lat, "EPSG:32650", 1000.0, 10.0, 1000.0)
    base = prepare_dem(_tif(bh, bt, "EPSG:32650")).grid
    oh, ot = _flat(lon, lat, "EPSG:4547", 100.0, 1.0, 950.0)  # an old, finer, small survey
    old = prepare_dem(_tif(oh, ot, "EPSG:4547")).grid
    nh, nt = _flat(lon, lat, "EPSG:4547", 300.0, 2.0, 900.0)  # a newer one all over it
    nh[10:20, 10:20] = NODATA  # an interior hole (filled from itself) does not matter
    new = prepare_dem(_tif(nh, nt, "EPSG:4547")).grid
    p = plan(base, [old, new], blend_cells=BLEND)
    assert p.used == (False, True)
    assert abs(p.transform.a) == pytest.approx(2.0, rel=2e-3)  # the hidden 1 m one's not used
    alone = compose(base, [new], BLEND)
    both = compose(base, [old, new], BLEND)
    assert np.array_equal(both.heights, alone.heights, equal_nan=True)
    # a no-data corner over the old one's area: it shows there, so it is used
    nh2 = nh.copy()
    nh2[:160, :160] = NODATA
    torn = prepare_dem(_tif(nh2, nt, "EPSG:4547")).grid
    assert plan(base, [old, torn], blend_cells=BLEND).used == (True, True)
    # the newer one ends just past the old one's edge (within its blend): used
    sh, st = _flat(lon, lat, "EPSG:4547", 104.0, 2.0, 900.0)
    short = prepare_dem(_tif(sh, st, "EPSG:4547")).grid
    assert plan(base, [old, short], blend_cells=BLEND).used == (True, True)
    # the old one newest: it lies over the other, both used
    assert plan(base, [new, old], blend_cells=BLEND).used == (True, True)
