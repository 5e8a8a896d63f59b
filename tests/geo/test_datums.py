"""Datum-correct ray casting on DEMs in many CRSs, checked against an independent ECEF march.

Each DEM is the real Aletsch relief (25 m cells) placed at a site in the CRS's area of use.
PitWatch casts rays through its local frame and the DEM's datum link; the reference
(`tests/geo/reference.py`, no app code) marches the same rays as straight lines in ECEF
and samples the DEM through a direct pyproj transform to the DEM's CRS, with the datum
binding the test itself builds. Refraction is 0 so both model the same physics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import rasterio
from affine import Affine
from pyproj import CRS, Geod, Transformer

from app.geo.datums import SiteTransformation, link_for
from app.geo.dem import DemGrid, outline
from app.geo.errors import GeoError
from app.geo.georef import Site
from app.geo.local import LocalFrame
from app.geo.raycast import LOCATED, Terrain
from tests.conftest import DEMS
from tests.geo.reference import bilinear, ecef_ray_hits

GEOD = Geod(ellps="WGS84")
XIAN_7 = (24.0, -123.0, -94.0, 0.02, -0.25, -0.13, 1.1)  # an illustrative site survey
BEIJING_3 = (15.8, -154.4, -82.3)
NZTM_WKT = rasterio.open(DEMS / "nz_elev_1000m_nztm.tif").crs.to_wkt()


def _relief() -> np.ndarray:
    """A 10 km square of the real Aletsch relief (25 m cells), no-data as NaN."""
    with rasterio.open(DEMS / "aletsch_aster_25m_epsg21781.tif") as src:
        h = src.read(1).astype(np.float32)
    h[h == 0] = np.nan
    return h[150:550, 150:550]


RELIEF = _relief()


def _reference_crs(code: str) -> tuple[CRS, SiteTransformation | None]:
    """The DEM CRS as the reference sees it (its own datum binding) and the site's tie."""
    if code == "EPSG:2383":
        p = ",".join(map(str, XIAN_7))
        proj = "+proj=tmerc +lat_0=0 +lon_0=114 +k=1 +x_0=500000 +y_0=0 +a=6378140 +rf=298.257"
        return CRS.from_proj4(f"{proj} +towgs84={p} +units=m"), SiteTransformation(XIAN_7)
    if code == "EPSG:2435":
        p = ",".join(map(str, BEIJING_3))
        proj = "+proj=tmerc +lat_0=0 +lon_0=114 +k=1 +x_0=500000 +y_0=0 +ellps=krass"
        return CRS.from_proj4(f"{proj} +towgs84={p} +units=m"), SiteTransformation(BEIJING_3)
    if code == "EPSG:4547":
        # CGCS2000 taken as coincident with WGS84: the same projection on WGS84 itself
        proj = "+proj=tmerc +lat_0=0 +lon_0=114 +k=1 +x_0=500000 +y_0=0 +datum=WGS84"
        return CRS.from_proj4(f"{proj} +units=m"), None
    if code == "WKT":
        return CRS.from_wkt(NZTM_WKT), None
    return CRS.from_user_input(code), None


# (CRS as PitWatch is given it, site lon, lat)
MATRIX = [
    ("EPSG:21781", 8.05, 46.45),
    ("EPSG:2056", 8.05, 46.45),
    ("EPSG:2383", 114.9, 25.8),
    ("EPSG:2435", 114.9, 25.8),
    ("EPSG:4547", 114.9, 25.8),
    ("EPSG:27700", -3.1, 54.5),
    ("EPSG:32650", 114.9, 25.8),
    ("WKT", 172.6, -43.5),
]


def _grid(code: str, lon: float, lat: float) -> tuple[DemGrid, CRS, Transformer]:
    """The relief centred on (lon, lat) in `code`, PitWatch's grid and the reference's CRS."""
    ref_crs, site = _reference_crs(code)
    given = CRS.from_wkt(NZTM_WKT) if code == "WKT" else CRS.from_user_input(code)
    to_ref = Transformer.from_crs("EPSG:4326", ref_crs, always_xy=True)
    x0, y0 = to_ref.transform(lon, lat)
    rows, cols = RELIEF.shape
    t = Affine(25.0, 0, x0 - cols * 12.5, 0, -25.0, y0 + rows * 12.5)
    link = link_for(given, *outline(t, RELIEF.shape), site)
    return DemGrid(RELIEF, t, given, link), ref_crs, to_ref


def _rays() -> np.ndarray:
    """60 azimuths x 3 depressions, ENU unit vectors."""
    az = np.radians(np.arange(0, 360, 6.0))
    out = []
    for el in np.radians([-3.0, -6.0, -12.0]):
        up = np.full_like(az, math.sin(el))
        out.append(np.column_stack([np.sin(az) * math.cos(el), np.cos(az) * math.cos(el), up]))
    return np.vstack(out)


@pytest.mark.parametrize(("code", "lon", "lat"), MATRIX, ids=[m[0] for m in MATRIX])
def test_hits_match_an_independent_ecef_march(code: str, lon: float, lat: float) -> None:
    """Median horizontal error under 0.05 cell, no ray missed by either side."""
    grid, ref_crs, to_ref = _grid(code, lon, lat)
    # the camera on the highest point of the middle of the scene, 30 m up
    r0, c0 = np.unravel_index(np.nanargmax(RELIEF[150:250, 150:250]), (100, 100))
    r0, c0 = r0 + 150, c0 + 150
    xc, yc = grid.transform * (c0 + 0.5, r0 + 0.5)
    clon, clat = Transformer.from_crs(ref_crs, "EPSG:4326", always_xy=True).transform(xc, yc)
    hc = float(RELIEF[r0, c0]) + 30.0
    dirs = _rays()
    site = Site(
        Terrain.from_grid(grid),
        LocalFrame.build(grid, clat, clon, 8000.0),
        hc,
        0.0,
        min_range_m=200.0,  # past the camera's own ridge, where slivers thinner than the
        max_range_m=8000.0,  # reference's 3 m step graze the ray
    )
    res = site.cast(dirs)
    e, n = res.ground_offsets()
    ok = res.status == LOCATED
    alon, alat = site.frame.enu_to_lonlat(e[ok], n[ok])
    ref = ecef_ray_hits(
        RELIEF, grid.transform, ref_crs, clat, clon, hc, dirs, 8000.0, min_range_m=200.0
    )
    rok = ref["status"] == "located"
    assert ok.sum() > 0.6 * len(dirs)
    assert np.array_equal(ok, rok), f"statuses differ on {np.flatnonzero(ok != rok)}"
    _, _, err = GEOD.inv(alon, alat, ref["lon"][rok], ref["lat"][rok])
    err = np.abs(err)
    assert np.median(err) < 0.05 * 25.0, (np.median(err), np.max(err))
    assert np.percentile(err, 90) < 0.25 * 25.0
    # heights: the app's hit height is the DEM's at the reference position
    dh = res.height[ok] - bilinear(RELIEF, grid.transform, *to_ref.transform(alon, alat))
    assert np.nanmedian(np.abs(dh)) < 0.5


@pytest.mark.parametrize(
    ("code", "what"),
    [
        ("EPSG:2383", "Xian 1980"),
        ("EPSG:2435", "Beijing 1954"),
        ("EPSG:4610", "Xian 1980"),
    ],
)
def test_ballpark_only_datums_are_refused_with_what_to_supply(code: str, what: str) -> None:
    """Xian 1980 and Beijing 1954 in Jiangxi have only PROJ's ballpark: refused, and the
    message names the CRS, the datum and the three ways to supply the transformation."""
    crs = CRS.from_user_input(code)
    x, y = Transformer.from_crs(4326, crs, always_xy=True).transform(114.9, 25.8)
    with pytest.raises(GeoError) as err:
        link_for(crs, [x], [y])
    msg = err.value.message
    assert code in msg and what in msg and "ballpark" in msg
    assert "towgs84" in msg and "pipeline" in msg and "site_transformation" in msg


def test_policy_per_datum_states_the_transformation_and_accuracy() -> None:
    """WGS84 is no change; CH1903 uses its Helmert (1.5 m); OSGB36 names the Helmert
    fallback and the missing OSTN15 grid; CGCS2000 is coincident to 1 m; ETRS89 1 m."""

    def at(code: str, lon: float, lat: float):  # type: ignore[no-untyped-def]
        crs = CRS.from_user_input(code)
        x, y = Transformer.from_crs(4326, crs, always_xy=True).transform(lon, lat)
        return link_for(crs, [x], [y])

    wgs = at("EPSG:32650", 114.9, 25.8)
    assert (wgs.method, wgs.accuracy_m) == ("none", 0.0)
    ch = at("EPSG:21781", 8.05, 46.45)
    assert ch.method == "epsg" and ch.accuracy_m == 1.5 and "CH1903 to WGS 84" in ch.description
    uk = at("EPSG:27700", -3.1, 54.5)
    assert uk.method == "epsg" and uk.accuracy_m == 2.0 and "OSGB36 to WGS 84 (6)" in uk.description
    assert "OSTN15" in (uk.note or "")
    cn = at("EPSG:4547", 114.9, 25.8)
    assert cn.method == "coincident" and cn.accuracy_m == 1.0
    eu = at("EPSG:25832", 9.0, 50.0)
    assert eu.method == "epsg" and eu.accuracy_m == 1.0
    # NAD27 without its grids is only good to 10 m: refused, naming the grid to install
    with pytest.raises(GeoError, match="us_noaa_conus"):
        at("EPSG:26717", -81.0, 36.0)
    # the stored record rebuilds exactly the same transformation
    again = type(ch).from_record(ch.crs, ch.record())
    x, y = np.array([650_000.0, 640_000.0]), np.array([150_000.0, 140_000.0])
    assert np.allclose(np.column_stack(again.to_wgs84(x, y)), np.column_stack(ch.to_wgs84(x, y)))


def test_site_transformation_conventions_and_plausibility() -> None:
    """Coordinate-frame rotations are the position-vector ones negated; a shift of
    kilometres (wrong units or sign) is refused, naming the field."""
    crs = CRS.from_epsg(2383)
    x, y = Transformer.from_crs(4326, crs, always_xy=True).transform(114.9, 25.8)
    pv = link_for(crs, [x], [y], SiteTransformation(XIAN_7))
    cf = SiteTransformation(
        (*XIAN_7[:3], -XIAN_7[3], -XIAN_7[4], -XIAN_7[5], XIAN_7[6]), "coordinate_frame"
    )
    lcf = link_for(crs, [x], [y], cf)
    assert np.allclose(pv.to_wgs84(x, y), lcf.to_wgs84(x, y), atol=1e-10)
    # against pyproj's own +towgs84 (position vector) directly
    direct = CRS.from_proj4(
        "+proj=tmerc +lon_0=114 +x_0=500000 +k=1 +a=6378140 +rf=298.257 +towgs84="
        + ",".join(map(str, XIAN_7))
    )
    lon, lat = Transformer.from_crs(direct, 4326, always_xy=True).transform(x, y)
    assert np.allclose(pv.to_wgs84(x, y), (lon, lat), atol=1e-9)
    # a pipeline the wrong way round (projecting instead of un-projecting) lands far away
    wrong = "+proj=pipeline +step +proj=tmerc +lon_0=114 +x_0=500000 +a=6378140 +rf=298.257"
    with pytest.raises(GeoError) as err:
        link_for(crs, [x], [y], SiteTransformation(pipeline=wrong))
    assert err.value.field == "pipeline" and "direction" in err.value.message
    right = (
        "+proj=pipeline +step +inv +proj=tmerc +lon_0=114 +x_0=500000 +a=6378140 +rf=298.257"
        " +step +proj=push +v_3 +step +proj=cart +a=6378140 +rf=298.257"
        " +step +proj=helmert +x=24 +y=-123 +z=-94 +step +inv +proj=cart +ellps=WGS84"
        " +step +proj=pop +v_3 +step +proj=unitconvert +xy_in=rad +xy_out=deg"
    )
    three = link_for(crs, [x], [y], SiteTransformation(XIAN_7[:3]))
    piped = link_for(crs, [x], [y], SiteTransformation(pipeline=right))
    assert piped.method == "pipeline"
    assert np.allclose(piped.to_wgs84(x, y), three.to_wgs84(x, y), atol=1e-9)
    with pytest.raises(GeoError, match="file name only"):
        SiteTransformation(pipeline="+proj=pipeline +step +proj=hgridshift +grids=/etc/passwd")


def test_no_crs_in_the_code_is_built_on_a_bare_ellipsoid() -> None:
    """The rule of DESIGN.md §3: every PROJ string the app builds names a datum (+datum=
    or +towgs84), never a bare +ellps= (an unknown datum PROJ joins without its shift)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "app"
    bad = []
    for path in root.rglob("*.py"):
        for no, line in enumerate(path.read_text().splitlines(), 1):
            if (
                "+proj=" in line
                and "+ellps=" in line
                and not re.search(r"\+(datum|towgs84)=", line)
            ):
                bad.append(f"{path.relative_to(root.parent)}:{no}: {line.strip()}")
    assert not bad, bad
    # and the local frame really is on the WGS84 datum: a CH1903 point 160 m off otherwise
    grid = DemGrid(RELIEF, Affine(25.0, 0, 640_000, 0, -25.0, 150_000), CRS.from_epsg(21781))
    lon, lat = Transformer.from_crs(21781, 4326, always_xy=True).transform(645_000, 145_000)
    frame = LocalFrame.build(grid, lat, lon, 5000.0)
    col, row = frame.enu_to_colrow(np.array([0.0]), np.array([0.0]))
    assert abs(col[0] - (5000 / 25 - 0.5)) < 0.01 and abs(row[0] - (5000 / 25 - 0.5)) < 0.01
