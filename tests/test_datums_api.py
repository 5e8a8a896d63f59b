"""Datum transformations over HTTP: stored and shown with every DEM, mine and zone; ballpark
datums refused unless the site's transformation is given; /locate heights checked against
an independent transform and sample of the stored DEM; licence axis order."""

from __future__ import annotations

import io

import numpy as np
import pytest
import rasterio
from affine import Affine
from fastapi.testclient import TestClient
from pyproj import CRS, Transformer
from rasterio.io import MemoryFile
from scipy.ndimage import minimum_filter
from sqlalchemy import select

from app.db.models import DemBlob
from tests.conftest import ADMIN, DEMS, upload_dem
from tests.geo.reference import bilinear

XIAN_7 = "24,-123,-94,0.02,-0.25,-0.13,1.1"
SHARED_DEMS = [
    ("aletsch_aster_25m_epsg21781.tif", 0),
    ("zion_srtm_90m_epsg4326.tif", None),
    ("small_30m_utm17s.tif", None),
    ("flat_epsg4326.tif", None),
    ("nz_elev_1000m_nztm.tif", None),
]


def _geotiff(
    crs: str, lon: float, lat: float, cell: float = 30.0, n: int = 120
) -> tuple[bytes, np.ndarray, Affine]:
    """A small hilly GeoTIFF in `crs` centred on (lon, lat) (datum-less placement), its
    heights and transform."""
    c = CRS.from_user_input(crs)
    x0, y0 = Transformer.from_crs(c.geodetic_crs, c, always_xy=True).transform(lon, lat)
    yy, xx = np.mgrid[0:n, 0:n]
    h = (200 + 80 * np.sin(xx / 9.0) * np.cos(yy / 13.0)).astype(np.float32)
    t = Affine(cell, 0, x0 - n * cell / 2, 0, -cell, y0 + n * cell / 2)
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=n,
            height=n,
            count=1,
            dtype="float32",
            crs=c.to_wkt(),
            transform=t,
        ) as dst:
            dst.write(h, 1)
        return bytes(mem.read()), h, t


def _post_dem(client: TestClient, blob: bytes, **form: str):  # type: ignore[no-untyped-def]
    """POST a DEM blob with form fields."""
    return client.post(
        "/api/v1/dems",
        headers=ADMIN,
        data={"name": "site", **form},
        files={"file": ("site.tif", io.BytesIO(blob), "image/tiff")},
    )


def test_dem_answers_say_which_transformation_and_how_accurate(client: TestClient) -> None:
    """CH1903: its Helmert, 1.5 m; WGS84 UTM: none; the list shows the same."""
    ch = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    tr = ch["datum_transformation"]
    assert tr["method"] == "epsg" and tr["accuracy_m"] == 1.5
    assert "CH1903 to WGS 84" in tr["description"] and tr["datum"] == "CH1903"
    utm = upload_dem(client, "small_30m_utm17s.tif")
    assert utm["datum_transformation"]["method"] == "none"
    listed = client.get("/api/v1/dems", headers=ADMIN).json()["items"]
    assert [d["datum_transformation"]["method"] for d in listed] == ["epsg", "none"]
    # the stored bounds come through the same transformation (an independent check)
    with rasterio.open(DEMS / "aletsch_aster_25m_epsg21781.tif") as src:
        b = src.bounds
    lon, lat = Transformer.from_crs(21781, 4326, always_xy=True).transform(
        [b.left, b.left, b.right, b.right], [b.top, b.bottom, b.top, b.bottom]
    )
    w, s, e, n = ch["bounds_wgs84"]
    assert np.allclose([w, s, e, n], [min(lon), min(lat), max(lon), max(lat)], atol=2e-5)


def test_ballpark_datum_dem_is_refused_until_the_site_gives_its_transformation(
    client: TestClient,
) -> None:
    """Xian 1980 GK: 422 naming the CRS and what to supply; towgs84 or a registered name
    makes it; bad parameters name their field."""
    blob = _geotiff("EPSG:2383", 114.9, 25.8)[0]
    r = _post_dem(client, blob)
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "file"]
    assert "EPSG:2383" in d["msg"] and "Xian 1980" in d["msg"] and "towgs84" in d["msg"]
    r = _post_dem(client, blob, towgs84="1,2")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "towgs84", r.text
    r = _post_dem(client, blob, towgs84="1,2,x")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "towgs84", r.text
    r = _post_dem(client, blob, towgs84=XIAN_7)
    assert r.status_code == 201, r.text
    tr = r.json()["datum_transformation"]
    assert tr["method"] == "towgs84" and tr["site"]["towgs84"] == [
        float(v) for v in XIAN_7.split(",")
    ]
    assert tr["accuracy_m"] is None and "not stated" in tr["note"]
    # a registered site transformation, referred to by name
    st = client.post(
        "/api/v1/datums/site-transformations",
        headers=ADMIN,
        json={
            "name": "jx-xian80",
            "towgs84": [float(v) for v in XIAN_7.split(",")],
            "accuracy_m": 0.3,
            "description": "Ganzhou survey 2019",
        },
    )
    assert st.status_code == 201, st.text
    dup = client.post(
        "/api/v1/datums/site-transformations",
        headers=ADMIN,
        json={"name": "jx-xian80", "towgs84": [1, 2, 3]},
    )
    assert dup.status_code == 409
    r = _post_dem(client, blob, site_transformation="jx-xian80")
    assert r.status_code == 201, r.text
    named_id = r.json()["id"]
    named = r.json()["datum_transformation"]
    assert named["accuracy_m"] == 0.3 and named["site"]["name"] == "jx-xian80"
    assert "jx-xian80" in named["description"]
    r = _post_dem(client, blob, site_transformation="nope")
    assert r.status_code == 422 and "nope" in r.json()["detail"][0]["msg"]
    r = _post_dem(client, blob, towgs84=XIAN_7, site_transformation="jx-xian80")
    assert r.status_code == 422 and "only one" in r.json()["detail"][0]["msg"]
    # deleting the name leaves the stored DEM's own copy of the parameters
    assert (
        client.delete(
            f"/api/v1/datums/site-transformations/{st.json()['id']}", headers=ADMIN
        ).status_code
        == 204
    )
    got = client.get(f"/api/v1/dems/{named_id}", headers=ADMIN)
    assert got.status_code == 200 and got.json()["datum_transformation"]["site"]["towgs84"]


def test_dry_run_check_and_auth(client: TestClient) -> None:
    """/datums/check answers what data would get; the registry needs admin to write."""
    r = client.post(
        "/api/v1/datums/check",
        headers=ADMIN,
        json={"crs": "EPSG:4547", "points": [[490_000, 2_860_000]]},
    )
    assert r.status_code == 200 and r.json()["method"] == "coincident", r.text
    r = client.post(
        "/api/v1/datums/check",
        headers=ADMIN,
        json={"crs": "EPSG:2435", "points": [[490_000, 2_860_000]]},
    )
    assert r.status_code == 422 and "Beijing 1954" in r.json()["detail"][0]["msg"]
    assert client.post("/api/v1/datums/check", json={"crs": "EPSG:4326"}).status_code == 401
    key = client.post(
        "/api/v1/auth/api-keys", headers=ADMIN, json={"name": "ro", "scopes": ["read"]}
    )
    if key.status_code == 201:
        ro = {"Authorization": f"Bearer {key.json()['key']}"}
        r = client.post(
            "/api/v1/datums/site-transformations",
            headers=ro,
            json={"name": "x", "towgs84": [1, 2, 3]},
        )
        assert r.status_code == 403


SQUARE_GK = [
    [489_000, 2_860_000],
    [489_500, 2_860_000],
    [489_500, 2_860_500],
    [489_000, 2_860_500],
    [489_000, 2_860_000],
]


def test_mines_and_zones_store_their_transformation(client: TestClient) -> None:
    """A CGCS2000 licence is coincident (1 m); a Xian 1980 one needs towgs84; a zone too."""
    body = {
        "name": "Dongkeng",
        "licence_no": "C3607002010",
        "crs": "EPSG:4547",
        "licensed_area": {"type": "Polygon", "coordinates": [SQUARE_GK]},
    }
    r = client.post("/api/v1/mines", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    tr = r.json()["datum_transformation"]
    assert tr["method"] == "coincident" and tr["accuracy_m"] == 1.0
    # independent: pyproj's own transform of the first corner
    lon, lat = Transformer.from_crs(4547, 4326, always_xy=True).transform(*SQUARE_GK[0])
    assert np.allclose(r.json()["licensed_area"]["coordinates"][0][0], [lon, lat], atol=1e-9)
    x80 = {**body, "licence_no": "X80", "crs": "EPSG:2383"}
    r = client.post("/api/v1/mines", headers=ADMIN, json=x80)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "crs"], r.text
    seven = [float(v) for v in XIAN_7.split(",")]
    r = client.post("/api/v1/mines", headers=ADMIN, json={**x80, "towgs84": seven})
    assert r.status_code == 201, r.text
    direct = CRS.from_proj4(
        "+proj=tmerc +lon_0=114 +x_0=500000 +k=1 +a=6378140 +rf=298.257 +towgs84=" + XIAN_7
    )
    lon, lat = Transformer.from_crs(direct, 4326, always_xy=True).transform(*SQUARE_GK[0])
    assert np.allclose(r.json()["licensed_area"]["coordinates"][0][0], [lon, lat], atol=1e-9)
    got = client.get(f"/api/v1/mines/{r.json()['id']}", headers=ADMIN).json()
    assert got["datum_transformation"]["method"] == "towgs84"
    z = client.post(
        "/api/v1/restricted-zones",
        headers=ADMIN,
        json={
            "name": "Reservoir",
            "crs": "EPSG:2383",
            "towgs84": seven,
            "area": {"type": "Polygon", "coordinates": [SQUARE_GK]},
        },
    )
    assert z.status_code == 201 and z.json()["datum_transformation"]["method"] == "towgs84"
    w = client.post(
        "/api/v1/restricted-zones",
        headers=ADMIN,
        json={
            "name": "Lake",
            "area": {
                "type": "Polygon",
                "coordinates": [[[114.9, 25.8], [114.91, 25.8], [114.91, 25.81], [114.9, 25.8]]],
            },
        },
    )
    assert w.status_code == 201 and w.json()["datum_transformation"]["method"] == "none"


def test_licence_corners_printed_northing_first_import_and_a_swap_is_caught(
    client: TestClient,
) -> None:
    """Chinese licences print X = northing, Y = easting (with the zone prefix): imported with
    xy_order=northing_easting they land where pyproj puts them; the same file read the
    other way round is a 422 that says the axes look swapped."""
    rows = ["mine,ring,point,x,y"]
    for i, (e, n) in enumerate(SQUARE_GK[:-1]):
        rows.append(f"Dongkeng,0,{i},{n},{38_000_000 + e}")  # X northing, Y prefixed easting
    text = "\n".join(rows).encode()

    def imp(order: str):  # type: ignore[no-untyped-def]
        return client.post(
            "/api/v1/mines/import",
            headers=ADMIN,
            data={"crs": "EPSG:4526", "xy_order": order},
            files={"file": ("corners.csv", io.BytesIO(text), "text/csv")},
        )

    bad = imp("easting_northing")
    assert bad.status_code == 422, bad.text
    assert "swapped" in bad.json()["detail"][0]["msg"]
    good = imp("northing_easting")
    assert good.status_code == 201, good.text
    ring = good.json()["items"][0]["licensed_area"]["coordinates"][0]
    lon, lat = Transformer.from_crs(4526, 4326, always_xy=True).transform(
        38_000_000 + SQUARE_GK[0][0], SQUARE_GK[0][1]
    )
    assert np.allclose(ring[0], [lon, lat], atol=1e-9)
    assert good.json()["items"][0]["datum_transformation"]["method"] == "coincident"
    # EPSG:4547's definition is northing-first; PitWatch takes easting first everywhere
    assert CRS.from_epsg(4547).axis_info[0].direction == "north"


def _stored_grid(client: TestClient, dem_id: int) -> tuple[np.ndarray, Affine, CRS]:
    """The DEM as PitWatch stored it, read with rasterio."""
    with client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        blob = s.scalar(select(DemBlob.data).where(DemBlob.dem_id == dem_id))
    with MemoryFile(blob) as mem, mem.open() as src:
        return src.read(1), src.transform, CRS.from_wkt(src.crs.to_wkt())


CAL = {
    "intrinsics": {"model": "linear_zoom", "fx1": 1000, "fy1": 1000, "cx": 959.5, "cy": 539.5},
    "mount": {"azimuth_offset_deg": 0},
    "refraction_k": 0.13,
}


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # geometry, not storage
@pytest.mark.parametrize(("name", "nodata"), SHARED_DEMS, ids=[d[0][:6] for d in SHARED_DEMS])
def test_locate_height_is_the_dem_height_at_the_returned_position(
    client: TestClient, name: str, nodata: float | None
) -> None:
    """On every shared DEM: the located height equals an independent bilinear sample of
    the stored DEM at the returned lat/lon taken through a direct pyproj transform
    (< 0.5 m); the camera's ground height equals the frame's height under it (< 0.1 m)."""
    dem = upload_dem(client, name, nodata)
    heights, t, crs = _stored_grid(client, dem["id"])
    heights = heights.astype(float)
    to_dem = Transformer.from_crs(4326, crs, always_xy=True)
    # the camera on the highest cell of the middle ninth with only valid cells around it
    # (a spike next to no-data would put it on a knife edge), a quarter cell off centre
    rows, cols = heights.shape
    clean = np.where(minimum_filter(np.isfinite(heights), size=7), heights, np.nan)
    mid = clean[rows // 3 : 2 * rows // 3, cols // 3 : 2 * cols // 3]
    r0, c0 = np.unravel_index(np.nanargmax(mid), mid.shape)
    x, y = t * (c0 + cols // 3 + 0.25, r0 + rows // 3 + 0.25)
    lon, lat = to_dem.transform(x, y, direction="INVERSE")
    cam = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "c",
            "latitude": lat,
            "longitude": lon,
            "mast_height_m": 40,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem["id"],
        },
    )
    assert cam.status_code == 201, cam.text
    cid = cam.json()["id"]
    assert client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=CAL)
    ground = client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()["ground_height_m"]
    under = client.post(
        f"/api/v1/cameras/{cid}/project",
        headers=ADMIN,
        json={"ptz": {"pan": 0, "tilt": -10, "zoom": 1}, "points": [[lon, lat]]},
    ).json()["results"][0]["height_m"]
    assert abs(ground - under) < 0.1
    assert abs(ground - float(bilinear(heights, t, x, y))) < 0.1
    got = []
    for pan in range(0, 360, 45):
        r = client.post(
            f"/api/v1/cameras/{cid}/locate",
            headers=ADMIN,
            json={
                "ptz": {"pan": pan, "tilt": -12, "zoom": 1},
                "points": [[u, v] for u in (200, 960, 1700) for v in (600, 1000)],
            },
        )
        assert r.status_code == 200, r.text
        got += [p for p in r.json()["results"] if p["status"] == "located"]
    assert len(got) >= 10
    px, py = to_dem.transform([p["longitude"] for p in got], [p["latitude"] for p in got])
    ref = bilinear(heights, t, np.asarray(px), np.asarray(py))
    dh = np.abs(np.array([p["height_m"] for p in got]) - ref)
    assert np.nanmax(dh) < 0.5, dh


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # geometry, not storage
def test_reference_points_in_a_survey_crs_fit_like_their_wgs84_twins(client: TestClient) -> None:
    """The Aletsch GCP file as surveyed (LV03 x/y) fits exactly like the same points
    converted by pyproj to WGS84; the fit names the transformation; bad bodies are 422s."""
    import csv

    from tests.conftest import SHARED
    from tests.test_calibration_api import POSE_MOUNT, SEVEN, _aletsch_points, _camera

    cid = _camera(
        client, 1024, 763, 46.4314217451, 8.0932998841, mast_height_m=None, height_m=2929.03
    )
    url = f"/api/v1/cameras/{cid}/calibrations/reference-points"
    intr = {"model": "fov_table", "entries": [{"zoom": 1, "hfov_deg": 2 * 31.5386631717}]}
    geo = _aletsch_points()
    with (SHARED / "photo-aletsch" / "gcps_lv03.csv").open() as f:
        rows = list(csv.DictReader(f))
    xy = [
        {
            **{k: p[k] for k in ("pan", "tilt", "zoom", "u", "v", "height", "label")},
            "x": float(r["x_lv03_m"]),
            "y": float(r["y_lv03_m"]),
        }
        for p, r in zip(geo, rows, strict=True)
    ]
    common = {"fit": SEVEN, "intrinsics": intr, "initial_mount": POSE_MOUNT, "save": False}
    a = client.post(url, headers=ADMIN, json={**common, "points": geo})
    b = client.post(url, headers=ADMIN, json={**common, "points": xy, "crs": "EPSG:21781"})
    assert a.status_code == 201 and b.status_code == 201, (a.text, b.text)
    assert abs(a.json()["fit"]["rms_px"] - b.json()["fit"]["rms_px"]) < 1e-6
    tr = b.json()["fit"]["datum_transformation"]
    assert tr["method"] == "epsg" and "CH1903" in tr["description"]
    assert a.json()["fit"]["datum_transformation"] is None
    r = client.post(url, headers=ADMIN, json={**common, "points": xy})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "crs"]
    both = [{**xy[0], "latitude": 46.4, "longitude": 8.0}, *xy[1:]]
    r = client.post(url, headers=ADMIN, json={**common, "points": both, "crs": "EPSG:21781"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == ["body", "points", 0]


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # geometry, not storage
def test_geographic_dem_on_another_datum_keeps_its_transformation(client: TestClient) -> None:
    """Xian 1980 geographic (EPSG:4610) with the site's towgs84 is resampled to UTM on its
    own datum; the stored height at a source cell, found through an independent pyproj
    transform of that cell's WGS84 position, is the source's (resampling only, < 0.5 m)."""
    blob, h, t = _geotiff("EPSG:4610", 114.9, 25.8, 0.0005, 100)
    assert _post_dem(client, blob).status_code == 422
    r = _post_dem(client, blob, towgs84="15.8,-154.4,-82.3")
    assert r.status_code == 201, r.text
    dem = r.json()
    assert dem["resampled"] and dem["datum_transformation"]["method"] == "towgs84"
    assert dem["datum_transformation"]["via"]
    heights, st, _ = _stored_grid(client, dem["id"])
    ref = CRS.from_proj4("+proj=longlat +a=6378140 +rf=298.257 +towgs84=15.8,-154.4,-82.3")
    cells = [(50.5, 40.5), (20.5, 70.5), (80.5, 15.5)]
    for c, rr in cells:
        lon, lat = Transformer.from_crs(ref, 4326, always_xy=True).transform(*(t * (c, rr)))
        # the stored grid is on Xian 1980 UTM: reach it from WGS84 with the same towgs84
        utm = CRS.from_proj4("+proj=utm +zone=50 +a=6378140 +rf=298.257 +towgs84=15.8,-154.4,-82.3")
        x, y = Transformer.from_crs(4326, utm, always_xy=True).transform(lon, lat)
        got = float(bilinear(heights.astype(float), st, x, y))
        assert abs(got - float(h[int(rr), int(c)])) < 0.5, (c, rr, got)


def test_hostile_datum_inputs_are_clear_4xx(client: TestClient) -> None:
    """File-reading pipelines, absurd TOWGS84 inside a CRS, a site tie on a WGS84 CRS,
    bools as numbers, datum fields without their area, import form loc, a name raced."""
    from concurrent.futures import ThreadPoolExecutor

    square = {"type": "Polygon", "coordinates": [SQUARE_GK]}
    base = {"name": "M", "licence_no": "L1", "crs": "EPSG:2383", "licensed_area": square}
    for pipe in (
        "+proj=pipeline +step +proj=defmodel +model=/tmp/x.json",
        "+proj=pipeline +step +proj=hgridshift +grids=@/etc/passwd",
        'COORDINATEOPERATION["proj=pipeline"]',
        "+proj=pipeline +step +init=epsg:4326",
    ):
        r = client.post("/api/v1/mines", headers=ADMIN, json={**base, "pipeline": pipe})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "pipeline", r.text
    absurd = (
        "+proj=somerc +lat_0=46.95 +lon_0=7.44 +k_0=1 +x_0=600000 +y_0=200000 "
        "+ellps=bessel +towgs84=1000000,0,0 +units=m"
    )
    sq_ch = [[650000, 150000], [650500, 150000], [650500, 150500], [650000, 150000]]
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={**base, "crs": absurd, "licensed_area": {"type": "Polygon", "coordinates": [sq_ch]}},
    )
    assert r.status_code == 422 and "TOWGS84" in r.json()["detail"][0]["msg"], r.text
    wgs = {"type": "Polygon", "coordinates": [[[10, 40], [10.1, 40], [10.1, 40.1], [10, 40]]]}
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={**base, "crs": "EPSG:4326", "licensed_area": wgs, "towgs84": [1000, 1000, 1000]},
    )
    assert r.status_code == 422 and "WGS 84 datum already" in r.json()["detail"][0]["msg"]
    r = client.post("/api/v1/mines", headers=ADMIN, json={**base, "towgs84": [True, False, True]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "towgs84"]
    ok = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={**base, "towgs84": [float(v) for v in XIAN_7.split(",")]},
    )
    assert ok.status_code == 201, ok.text
    r = client.put(f"/api/v1/mines/{ok.json()['id']}", headers=ADMIN, json={"towgs84": [1, 2, 3]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "towgs84"]
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:2383", "towgs84": "1,2"},
        files={"file": ("c.csv", io.BytesIO(b"mine,ring,point,x,y\nA,0,0,1,2\n"), "text/csv")},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "towgs84"], r.text

    def register(_: int) -> int:
        return client.post(
            "/api/v1/datums/site-transformations",
            headers=ADMIN,
            json={"name": "race", "towgs84": [1.0, 2.0, 3.0]},
        ).status_code

    with ThreadPoolExecutor(6) as pool:
        codes = sorted(pool.map(register, range(6)))
    assert codes == [201, 409, 409, 409, 409, 409], codes
