"""OGC API - Features at /ogc: documents, paging, bbox, datetime, CRS (Part 2), HTML,
query keys; read by real clients (owslib, GDAL's OAPIF driver) from a real server."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import httpx
import numpy as np
import pyogrio
import pytest
import shapely
from fastapi.testclient import TestClient
from owslib.ogcapi.features import Features
from pyproj import Transformer
from shapely.geometry import box, shape

from app.main import create_app
from app.services.log_redact import QueryKeyRedactor
from tests.conftest import ADMIN, ADMIN_KEY, make_settings
from tests.ingest_helpers import fast_alarms, make_site, post_frame, raise_alarm, t0
from tests.servers import running_server, server_env

CRS84 = "http://www.opengis.net/def/crs/OGC/1.3/CRS84"
EPSG = "http://www.opengis.net/def/crs/EPSG/0/{}"
COLLECTIONS = {
    "mines",
    "zones",
    "cameras",
    "camera_footprints",
    "incidents",
    "alarms",
    "detections",
}
TO_GK = Transformer.from_crs(4326, 4547, always_xy=True)


def _gk_mine(client: TestClient, i: int, name: str | None = None, **kw: Any) -> dict[str, Any]:
    """A 600 m x 400 m licence in CGCS2000 Gauss-Krüger (EPSG:4547), the i-th to the east."""
    e0, n0 = TO_GK.transform(114.30, 25.80)
    e0 += i * 1000
    ring = [[e0, n0], [e0 + 600, n0], [e0 + 600, n0 + 400], [e0, n0 + 400], [e0, n0]]
    body = {
        "name": name or f"Pit {i}",
        "licence_no": f"C36070020{i:02d}",
        "licensed_area": {"type": "Polygon", "coordinates": [ring]},
        "crs": "EPSG:4547",
        "valid_from": f"{2010 + i}-01-01",
        "valid_to": f"{2020 + i}-12-31",
        "min_elevation_m": 180.0 + i,
        "max_elevation_m": 320.0,
        "vertical_datum": "1985国家高程基准",
        **kw,
    }
    r = client.post("/api/v1/mines", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return {**r.json(), "gk": ring}


def _get(client: TestClient, url: str, **kw: Any) -> Any:
    """GET with the admin key; asserts 200."""
    r = client.get(url, headers=kw.pop("headers", ADMIN), **kw)
    assert r.status_code == 200, r.text
    return r


def _mine_attrs(m: dict[str, Any]) -> dict[str, Any]:
    """A /api/v1/mines answer without its geometry and id (a feature's properties)."""
    return {k: v for k, v in m.items() if k not in ("licensed_area", "id", "gk")}


def _same_times(got: dict[str, Any], want: dict[str, Any]) -> None:
    """Equal attributes, times compared as instants."""
    from datetime import datetime

    for k in ("created_at", "updated_at"):
        assert datetime.fromisoformat(got.pop(k).replace("Z", "+00:00")) == datetime.fromisoformat(
            want.pop(k).replace("Z", "+00:00")
        )
    assert got == want


def test_landing_conformance_and_collections(client: TestClient) -> None:
    mine = _gk_mine(client, 0)
    land = _get(client, "/ogc").json()
    rels = {ln["rel"]: ln["href"] for ln in land["links"]}
    assert rels["service-desc"].endswith("/openapi.json")
    assert rels["conformance"].endswith("/ogc/conformance")
    assert rels["data"].endswith("/ogc/collections")
    conf = _get(client, "/ogc/conformance").json()["conformsTo"]
    for c in ("core", "geojson", "html", "oas30"):
        assert f"http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/{c}" in conf
    assert "http://www.opengis.net/spec/ogcapi-features-2/1.0/conf/crs" in conf
    cols = {c["id"]: c for c in _get(client, "/ogc/collections").json()["collections"]}
    assert set(cols) == COLLECTIONS
    for c in cols.values():
        assert c["crs"][:2] == [CRS84, EPSG.format(4326)] and c["storageCrs"] == CRS84
    assert EPSG.format(4547) in cols["mines"]["crs"]
    one = _get(client, "/ogc/collections/mines").json()
    assert one["id"] == "mines" and any(ln["rel"] == "items" for ln in one["links"])
    bounds = shape(mine["licensed_area"]).bounds  # the extent QGIS zooms to
    assert one["extent"]["spatial"]["bbox"][0] == pytest.approx(list(bounds), abs=1e-9)
    assert client.get("/ogc/collections/nope", headers=ADMIN).status_code == 404
    assert client.get("/ogc/collections/mines/items/999", headers=ADMIN).status_code == 404
    assert client.get("/ogc").status_code == 401


def test_paging_bbox_and_datetime(client: TestClient) -> None:
    mines = [_gk_mine(client, i) for i in range(5)]
    seen, url, pages = [], "/ogc/collections/mines/items?limit=2", 0
    while url:
        r = _get(client, url)
        assert r.headers["content-type"] == "application/geo+json"
        fc = r.json()
        assert fc["numberMatched"] == 5 and fc["numberReturned"] == len(fc["features"]) <= 2
        assert fc["timeStamp"].endswith("Z")
        seen += [f["id"] for f in fc["features"]]
        nxt = [ln["href"] for ln in fc["links"] if ln["rel"] == "next"]
        assert pages == 0 or any(ln["rel"] == "prev" for ln in fc["links"])
        url, pages = (nxt[0] if nxt else ""), pages + 1
    assert seen == [m["id"] for m in mines] and pages == 3

    # bbox: the features whose licence meets it, as shapely says
    bb = (114.3055, 25.799, 114.3165, 25.81)
    want = [m["id"] for m in mines if box(*bb).intersects(shape(m["licensed_area"]))]
    assert 1 <= len(want) < 5
    fc = _get(client, "/ogc/collections/mines/items", params={"bbox": ",".join(map(str, bb))})
    assert [f["id"] for f in fc.json()["features"]] == want
    # the same bbox in EPSG:4326 axis order (lat, lon)
    lat_lon = f"{bb[1]},{bb[0]},{bb[3]},{bb[2]}"
    fc = _get(
        client,
        "/ogc/collections/mines/items",
        params={"bbox": lat_lon, "bbox-crs": EPSG.format(4326)},
    )
    assert [f["id"] for f in fc.json()["features"]] == want

    # datetime: licence validity [2010+i, 2020+i] meets the instant or interval
    def ids(when: str) -> list[int]:
        r = _get(client, "/ogc/collections/mines/items", params={"datetime": when})
        return [f["id"] for f in r.json()["features"]]

    ms = [m["id"] for m in mines]
    assert ids("2021-06-01T00:00:00Z") == ms[1:]
    assert ids("../2011-06-01") == ms[:2]
    assert ids("2024-01-01T00:00:00Z/..") == ms[4:]
    assert ids("2000-01-01T00:00:00Z/2030-01-01T00:00:00Z") == ms


def test_crs_reprojection_matches_pyproj(client: TestClient) -> None:
    m = _gk_mine(client, 0)
    want_ll = m["licensed_area"]["coordinates"][0]
    # EPSG:4547 in its authority axis order (northing, easting), as pyproj gives it directly
    direct = Transformer.from_crs("EPSG:4326", "EPSG:4547")  # lat, lon -> x north, y east
    for crs, expect, tol in (
        (EPSG.format(4547), [list(direct.transform(lat, lon)) for lon, lat in want_ll], 1e-3),
        (EPSG.format(4326), [[lat, lon] for lon, lat in want_ll], 1e-12),
        (CRS84, want_ll, 0),
    ):
        for url in ("/ogc/collections/mines/items", f"/ogc/collections/mines/items/{m['id']}"):
            r = _get(client, url, params={"crs": crs})
            assert r.headers["content-crs"] == f"<{crs}>"
            body = r.json()
            feat = body["features"][0] if "features" in body else body
            got = feat["geometry"]["coordinates"][0]
            assert len(got) == len(expect)
            for g, e in zip(got, expect, strict=True):
                assert g == pytest.approx(e, abs=tol)
    # the licence comes back in the coordinates it was filed in (north, east order)
    r = _get(client, "/ogc/collections/mines/items", params={"crs": EPSG.format(4547)})
    got = r.json()["features"][0]["geometry"]["coordinates"][0]
    for g, (e, n) in zip(got, m["gk"], strict=True):
        assert g == pytest.approx([n, e], abs=1e-3)
    # a bbox in EPSG:4547 (north, east order) around the licence
    e0, n0 = m["gk"][0]
    bb = f"{n0 - 10},{e0 - 10},{n0 + 10},{e0 + 10}"
    r = _get(
        client, "/ogc/collections/mines/items", params={"bbox": bb, "bbox-crs": EPSG.format(4547)}
    )
    assert [f["id"] for f in r.json()["features"]] == [m["id"]]
    bb = f"{n0 + 5000},{e0},{n0 + 6000},{e0 + 10}"
    r = _get(
        client, "/ogc/collections/mines/items", params={"bbox": bb, "bbox-crs": EPSG.format(4547)}
    )
    assert r.json()["features"] == []


@pytest.mark.parametrize(
    ("params", "name", "status"),
    [
        ({"bbox": "1,2,3"}, "bbox", 400),
        ({"bbox": "a,b,c,d"}, "bbox", 400),
        ({"bbox": "0,0,1,100"}, "bbox", 400),
        ({"bbox-crs": EPSG.format(4326)}, "bbox-crs", 400),
        ({"bbox": "0,0,1,1", "bbox-crs": "EPSG:nope"}, "bbox-crs", 400),
        ({"datetime": "yesterday"}, "datetime", 400),
        ({"datetime": "2024-02-01T00:00:00Z/2024-01-01T00:00:00Z"}, "datetime", 400),
        ({"datetime": "../.."}, "datetime", 400),
        ({"crs": EPSG.format(3857)}, "crs", 400),
        ({"crs": "not a crs"}, "crs", 400),
        ({"limit": "0"}, "limit", 400),
        ({"limit": "x"}, "limit", 400),
        ({"offset": "-1"}, "offset", 400),
        ({"f": "xml"}, "f", 400),
    ],
)
def test_bad_parameters_are_4xx_naming_them(
    client: TestClient, params: dict[str, str], name: str, status: int
) -> None:
    r = client.get("/ogc/collections/mines/items", headers=ADMIN, params=params)
    assert r.status_code == status, r.text
    assert name in [d["loc"][-1] for d in r.json()["detail"]], r.text


def test_html_is_escaped(client: TestClient) -> None:
    m = _gk_mine(client, 0, name="<script>alert(1)</script>")
    for url in (
        "/ogc/collections/mines/items?f=html",
        f"/ogc/collections/mines/items/{m['id']}?f=html",
    ):
        r = _get(client, url)
        assert r.headers["content-type"].startswith("text/html")
        assert "<script>alert" not in r.text and "&lt;script&gt;alert(1)&lt;/script&gt;" in r.text
    r = _get(client, "/ogc/collections", headers={**ADMIN, "Accept": "text/html"})
    assert r.headers["content-type"].startswith("text/html") and "camera_footprints" in r.text
    r = _get(client, "/ogc/collections", headers={**ADMIN, "Accept": "application/json"})
    assert r.headers["content-type"] == "application/json"


def _key(client: TestClient, scopes: list[str]) -> str:
    """A new API key with these scopes."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "gis", "scopes": scopes})
    assert r.status_code == 201, r.text
    return str(r.json()["key"])


def test_query_keys(db_url: str, tmp_path: Path) -> None:
    with TestClient(create_app(make_settings(db_url, tmp_path))) as c:
        _gk_mine(c, 0)
        _gk_mine(c, 1)
        read = _key(c, ["read"])
        r = c.get("/ogc/collections/mines/items", params={"key": read})
        assert r.status_code == 401 and "PITWATCH_QUERY_KEYS" in r.text  # off by default
        assert c.get("/ogc", headers={"Authorization": f"Bearer {read}"}).status_code == 200
    with TestClient(create_app(make_settings(db_url, tmp_path, query_keys=True))) as c:
        r = c.get("/ogc/collections/mines/items", params={"key": read, "limit": 1})
        assert r.status_code == 200, r.text
        nxt = next(ln["href"] for ln in r.json()["links"] if ln["rel"] == "next")
        assert parse_qs(urlsplit(nxt).query)["key"] == [read]  # paging keeps the key
        r = c.get(nxt)
        assert r.status_code == 200 and r.json()["numberReturned"] == 1
        land = c.get("/ogc", params={"key": read}).json()
        data = next(ln["href"] for ln in land["links"] if ln["rel"] == "data")
        assert parse_qs(urlsplit(data).query)["key"] == [read]
        wide = _key(c, ["read", "operate"])
        assert c.get("/ogc/collections", params={"key": wide}).status_code == 403
        assert c.get("/ogc/collections", params={"key": "wrong"}).status_code == 401
        assert c.get("/ogc/collections").status_code == 401


def test_access_log_redacts_query_keys() -> None:
    rec = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5", "GET", "/ogc/collections?f=json&key=pw_secret123&limit=5", "1.1", 200),
        None,
    )
    assert QueryKeyRedactor().filter(rec)
    line = rec.getMessage()
    assert "pw_secret123" not in line and "key=***&limit=5" in line
    assert any(isinstance(f, QueryKeyRedactor) for f in logging.getLogger("uvicorn.access").filters)


def test_server_log_has_no_query_key(client: TestClient, db_url: str, tmp_path: Path) -> None:
    """`pitwatch serve`'s own access log shows key=*** for a query key that was used."""
    read = _key(client, ["read"])
    env = server_env(db_url, tmp_path, PITWATCH_QUERY_KEYS="true")
    log_path = tmp_path / "serve.log"
    with running_server(env, log_path=log_path) as base:
        r = httpx.get(f"{base}/ogc/collections", params={"key": read}, timeout=10)
        assert r.status_code == 200, r.text
    text = log_path.read_text()
    assert "/ogc/collections?key=*** HTTP/1.1" in text, text[-2000:]
    assert read not in text


def _scene(client: TestClient) -> dict[str, Any]:
    """Mines, a zone, a calibrated camera with a frame, an alarm, its incident and detections."""
    site = make_site(client)
    fast_alarms(client, site.mine_id)
    post_frame(client, site, t0())
    det = raise_alarm(client, site, "t1")
    assert det["alarm_id"] is not None
    return {"site": site, "detection": det}


def test_every_collection_holds_its_rows(client: TestClient) -> None:
    sc = _scene(client)
    site = sc["site"]

    def feats(cid: str) -> list[dict[str, Any]]:
        return _get(client, f"/ogc/collections/{cid}/items?limit=1000").json()["features"]

    mines = client.get("/api/v1/mines", headers=ADMIN).json()["items"]
    assert [f["id"] for f in feats("mines")] == [m["id"] for m in mines]
    for f, m in zip(feats("mines"), mines, strict=True):
        assert f["geometry"] == m["licensed_area"]
        _same_times(dict(f["properties"]), _mine_attrs(m))
    assert [f["id"] for f in feats("zones")] == [site.zone_id]
    cam = client.get(f"/api/v1/cameras/{site.camera_id}", headers=ADMIN).json()
    (c,) = feats("cameras")
    assert c["geometry"]["coordinates"] == [cam["longitude"], cam["latitude"]]
    (fp,) = feats("camera_footprints")
    want = client.get(
        f"/api/v1/cameras/{site.camera_id}/footprint",
        headers=ADMIN,
        params={"pan": 270, "tilt": -8, "zoom": 1},
    ).json()
    assert shape(fp["geometry"]).equals_exact(shape(want["geometry"]), 1e-9)
    alarm_id = sc["detection"]["alarm_id"]
    alarm = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["alarm"]
    (a,) = feats("alarms")
    assert a["id"] == alarm["id"]
    assert a["geometry"]["coordinates"] == [alarm["longitude"], alarm["latitude"]]
    (inc,) = feats("incidents")
    assert inc["properties"]["mine_id"] == site.mine_id and inc["properties"]["status"] == "open"
    dets = feats("detections")
    d = next(f for f in dets if f["id"] == sc["detection"]["id"])
    assert d["geometry"]["coordinates"] == pytest.approx(
        [sc["detection"]["longitude"], sc["detection"]["latitude"]], abs=1e-12
    )
    assert d["properties"]["relation"] == "cross_border"
    # bbox and datetime on points: the database narrows, the answer is exact
    lon, lat = d["geometry"]["coordinates"]
    for cid in ("detections", "alarms", "incidents"):

        def ids(**params: str) -> set[int]:
            r = _get(client, f"/ogc/collections/{cid}/items", params=params)  # noqa: B023
            return {f["id"] for f in r.json()["features"]}

        everything = {f["id"] for f in feats(cid)}
        assert ids(bbox=f"{lon - 0.01},{lat - 0.01},{lon + 0.01},{lat + 0.01}") == everything
        assert ids(bbox=f"{lon + 0.01},{lat - 0.01},{lon + 0.02},{lat + 0.01}") == set()
        assert ids(bbox=f"{lon + 0.01},{lat - 0.01},{lon},{lat + 0.01}") == everything  # 180°
        assert ids(datetime=f"{d['properties']['captured_at']}/..") == everything
        assert ids(datetime="2001-01-01T00:00:00Z/2001-01-02T00:00:00Z") == set()


FLAT_MINE_FIELDS = (
    "name",
    "licence_no",
    "valid_from",
    "valid_to",
    "licence_valid_today",
    "crs",
    "area_m2",
    "warning_band_m",
    "cross_border_radius_m",
    "alarm_inertia",
    "alarm_min_dwell_s",
    "min_elevation_m",
    "max_elevation_m",
    "vertical_datum",
    "vertical_datum_note",
)


def _plain(v: Any) -> Any:
    """A value read by OGR as JSON would give it (NaT/NaN as null, dates as text)."""
    if isinstance(v, np.datetime64):
        return None if np.isnat(v) else str(v)[:10]
    if isinstance(v, float | np.floating) and np.isnan(v):
        return None
    if isinstance(v, np.bool_ | np.integer | np.floating):
        return v.item()
    return v


def _gdal_read(url: str, layer: str, **open_options: str) -> Any:
    """GDAL's OAPIF driver reading one layer with the admin key as a bearer header.

    (GDAL_HTTP_HEADERS is not sent by OAPIF in GDAL 3.12: the driver's own Accept header
    replaces it; GDAL_HTTP_AUTH=BEARER adds `Authorization: Bearer <GDAL_HTTP_BEARER>`.)"""
    auth = {"GDAL_HTTP_AUTH": "BEARER", "GDAL_HTTP_BEARER": ADMIN_KEY}
    pyogrio.set_gdal_config_options(auth)
    try:
        return pyogrio.raw.read(f"OAPIF:{url}", layer=layer, **open_options)
    finally:
        pyogrio.set_gdal_config_options({k: None for k in auth})


def test_real_clients_read_every_collection(
    client: TestClient, db_url: str, tmp_path: Path
) -> None:
    _scene(client)
    mines = {m["id"]: m for m in [_gk_mine(client, i) for i in range(3)]}
    mines |= {
        m["id"]: m
        for m in client.get("/api/v1/mines", headers=ADMIN, params={"limit": 100}).json()["items"]
        if m["id"] not in mines
    }
    with running_server(server_env(db_url, tmp_path)) as base:
        api = Features(f"{base}/ogc", headers=ADMIN)
        assert {c["id"] for c in api.collections()["collections"]} == COLLECTIONS
        assert (
            "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core"
            in (api.conformance()["conformsTo"])
        )
        for cid in COLLECTIONS:
            assert api.collection(cid)["id"] == cid
            fc = api.collection_items(cid, limit=1000)
            assert fc["numberMatched"] == fc["numberReturned"] >= 1, cid
        # paging over more than `limit` items
        ids, offset = [], 0
        while True:
            fc = api.collection_items("mines", limit=2, offset=offset)
            ids += [f["id"] for f in fc["features"]]
            if not any(ln["rel"] == "next" for ln in fc["links"]):
                break
            offset += 2
        assert ids == sorted(mines) and len(ids) > 2
        bb = [114.3055, 25.799, 114.3165, 25.81]
        fc = api.collection_items("mines", bbox=bb, limit=10)
        assert {f["id"] for f in fc["features"]} == {
            i for i, m in mines.items() if box(*bb).intersects(shape(m["licensed_area"]))
        }
        one = api.collection_item("mines", str(ids[0]))
        assert one["id"] == ids[0]

        # GDAL/OGR OAPIF: the mines layer as /api/v1/mines gives it
        meta, _, geoms, fields = _gdal_read(f"{base}/ogc", "mines")
        names = list(meta["fields"])
        assert len(geoms) == len(mines)
        for i, wkb in enumerate(geoms):
            row = {n: fields[j][i] for j, n in enumerate(names)}
            mine = next(m for m in mines.values() if m["licence_no"] == row["licence_no"])
            got = shapely.from_wkb(wkb)
            assert got.equals_exact(shape(mine["licensed_area"]), 1e-9)
            for k in FLAT_MINE_FIELDS:
                assert _plain(row[k]) == mine[k], (k, row[k], mine[k])
            assert set(FLAT_MINE_FIELDS) <= set(names), names
        assert meta["crs"] == "OGC:CRS84" or 'AUTHORITY["OGC","CRS84"]' in meta["crs"]
        # and in the licences' own CRS (Part 2): GDAL asks crs=EPSG:4547 itself
        meta, _, geoms, fields = _gdal_read(f"{base}/ogc", "mines", CRS="EPSG:4547")
        assert "4547" in meta["crs"]
        licence = list(meta["fields"]).index("licence_no")
        to_gk = Transformer.from_crs("EPSG:4326", "EPSG:4547")  # lat, lon -> north, east
        for i, wkb in enumerate(geoms):
            mine = next(m for m in mines.values() if m["licence_no"] == fields[licence][i])
            got = shapely.from_wkb(wkb).exterior.coords
            for (x, y), (lon, lat) in zip(
                got, mine["licensed_area"]["coordinates"][0], strict=True
            ):
                north, east = to_gk.transform(lat, lon)
                assert (x, y) == pytest.approx((east, north), abs=1e-3)  # OGR: x = easting
