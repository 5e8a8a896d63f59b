"""Licence files as they come (issue 20 §2): Shapefile zips in GBK and UTF-8, GeoPackage,
KML / KMZ, the mapping and dry run, hardening, and the GeoPackage / Shapefile export."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio
import pytest
import shapely
from fastapi.testclient import TestClient
from pyogrio.raw import read as ogr_read
from pyogrio.raw import write as ogr_write
from pyproj import Geod, Transformer
from shapely.geometry import MultiPolygon, Polygon, shape

from tests.conftest import ADMIN

IMPORT = "/api/v1/mines/import"
TO_LL = Transformer.from_crs("EPSG:4547", "EPSG:4326", always_xy=True)
TO_GK = Transformer.from_crs("EPSG:4326", "EPSG:4547", always_xy=True)
# CGCS2000 / 3-degree Gauss-Kruger CM 114E: a licence near Daye, Hubei (~30.1°N)
E0, N0 = 512_345.678, 3_331_234.567


def _block(dx: float = 0.0, hole: bool = False) -> Polygon:
    """A 600 m x 400 m licence block (with a hole) in EPSG:4547."""
    outer = [(E0 + dx, N0), (E0 + dx + 600, N0), (E0 + dx + 600, N0 + 400), (E0 + dx, N0 + 400)]
    inner = [(E0 + dx + 200, N0 + 100), (E0 + dx + 300, N0 + 100), (E0 + dx + 300, N0 + 200)]
    return Polygon(outer, [inner] if hole else [])


def _ll(geom: Any) -> Any:
    """A EPSG:4547 geometry in WGS84 by pyproj directly."""
    return shapely.transform(geom, lambda xy: np.column_stack(TO_LL.transform(xy[:, 0], xy[:, 1])))


def _gk(geom: Any) -> Any:
    """A WGS84 geometry in EPSG:4547 by pyproj directly."""
    return shapely.transform(geom, lambda xy: np.column_stack(TO_GK.transform(xy[:, 0], xy[:, 1])))


def _same(a: Any, b: Any, tol: float) -> bool:
    """Equal up to vertex order and ring start, within `tol` (snapped to tol/1000 first so
    that float noise cannot change which vertex normalize() starts a ring at)."""

    def norm(g: Any) -> Any:
        return shapely.normalize(shapely.set_precision(g, tol / 1000))

    return bool(norm(a).equals_exact(norm(b), tol)) and a.geom_type == b.geom_type


def _write(path: Path, geoms: list[Any], cols: dict[str, list[Any]], **kw: Any) -> None:
    """A layer written by GDAL."""
    arrays = [np.array(v, dtype=object) for v in cols.values()]
    wkb = np.array([shapely.to_wkb(g) for g in geoms], dtype=object)
    ogr_write(
        str(path), wkb, arrays, list(cols), geometry_type=kw.pop("geometry_type", "Polygon"), **kw
    )


def _shp_zip(
    tmp: Path,
    geoms: list[Any],
    cols: dict[str, list[Any]],
    encoding: str,
    keep: tuple[str, ...] = ("shp", "shx", "dbf", "prj", "cpg"),
) -> bytes:
    """A zipped Shapefile in EPSG:4547, with only the side files in `keep`."""
    tmp.mkdir(parents=True, exist_ok=True)
    _write(
        tmp / "licence.shp",
        geoms,
        cols,
        driver="ESRI Shapefile",
        crs="EPSG:4547",
        encoding=encoding,
    )
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for ext in keep:
            zf.write(tmp / f"licence.{ext}", f"采矿权/licence.{ext}")
    return buf.getvalue()


def _post(client: TestClient, data: bytes, name: str, **form: str) -> Any:
    """POST an upload to the import."""
    return client.post(
        IMPORT,
        headers=ADMIN,
        data=form,
        files={"file": (name, io.BytesIO(data), "application/octet-stream")},
    )


def _post_as(client: TestClient, headers: dict[str, str], data: bytes, name: str) -> Any:
    """POST an upload to the import with these headers."""
    return client.post(IMPORT, headers=headers, files={"file": (name, io.BytesIO(data), "x")})


GBK_COLS = {
    "矿山名称": ["大冶铁矿", "铜绿山铜矿"],
    "许可证号": ["C4200002011013120110001", "C4200002011013120110002"],
    "有效期起": ["2020年1月1日", "2021-06-30"],
    "有效期止": ["2030/12/31", "20310630"],
    "开采标高": ["+320m至+180m", "+150米～-50米"],
}


def _mines(client: TestClient) -> list[dict[str, Any]]:
    """The stored mines."""
    return client.get("/api/v1/mines", headers=ADMIN).json()["items"]  # type: ignore[no-any-return]


@pytest.mark.parametrize("cpg", [True, False])
def test_gbk_shapefile_in_cgcs2000_gk(client: TestClient, tmp_path: Path, cpg: bool) -> None:
    keep = ("shp", "shx", "dbf", "prj", "cpg") if cpg else ("shp", "shx", "dbf", "prj")
    data = _shp_zip(tmp_path, [_block(), _block(1000)], GBK_COLS, "GBK", keep)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:  # really GBK bytes in the .dbf
        assert "大冶铁矿".encode("gbk") in zf.read("采矿权/licence.dbf")
    pre = _post(client, data, "licence.zip", dry_run="true")
    assert pre.status_code == 200, pre.text
    p = pre.json()
    assert p["format"] == "shapefile" and p["encoding"] == ("GBK" if cpg else "GB18030")
    assert p["crs"] == "EPSG:4547" and p["columns"] == list(GBK_COLS)
    assert p["mapping"]["name"] == "矿山名称" and p["mapping"]["licence_no"] == "许可证号"
    assert p["mapping"]["valid_to"] == "有效期止" and p["mapping"]["elevation_range"] == "开采标高"
    assert set(p["guessed"]) >= {"name", "licence_no", "valid_from", "valid_to", "elevation_range"}
    assert p["feature_count"] == 2 and p["mine_count"] == 2
    f0 = p["features"][0]
    assert (
        f0["name"] == "大冶铁矿" and f0["valid_from"] == "2020-01-01" and f0["action"] == "created"
    )
    assert (f0["min_elevation_m"], f0["max_elevation_m"]) == (180.0, 320.0)
    ll = _ll(_block())
    geod_area = abs(Geod(ellps="WGS84").geometry_area_perimeter(ll)[0])
    assert f0["area_m2"] == pytest.approx(geod_area, rel=1e-6)
    assert f0["bbox"] == pytest.approx(list(ll.bounds), abs=1e-9)
    assert _mines(client) == []  # the dry run stored nothing
    r = _post(client, data, "licence.zip")
    assert r.status_code == 201, r.text
    assert r.json()["encoding"] == p["encoding"] and r.json()["mapping"] == p["mapping"]
    m0, m1 = r.json()["items"]
    assert m0["name"] == "大冶铁矿" and m1["name"] == "铜绿山铜矿"
    assert m0["licence_no"] == "C4200002011013120110001" and m0["crs"] == "EPSG:4547"
    assert (m1["valid_from"], m1["valid_to"]) == ("2021-06-30", "2031-06-30")
    assert (m1["min_elevation_m"], m1["max_elevation_m"]) == (-50.0, 150.0)
    assert _same(shape(m0["licensed_area"]), ll, 1e-9)  # where pyproj puts it (~0.1 mm)
    assert _same(shape(m1["licensed_area"]), _ll(_block(1000)), 1e-9)


def test_utf8_shapefile_blocks_with_a_given_mapping(client: TestClient, tmp_path: Path) -> None:
    cols = {
        "矿名": ["青山石灰岩矿", "青山石灰岩矿"],
        "证号": ["C4200002019", "C4200002019"],
        "块号": [2, 1],
        "高程": ["+300m至+200m", "+250m至+100m"],
    }
    data = _shp_zip(tmp_path, [_block(1000), _block(hole=True)], cols, "UTF-8")
    bad = _post(client, data, "q.zip", mapping=json.dumps({"part": "区块号"}))
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "mapping", "part"]
    unknown = _post(client, data, "q.zip", mapping=json.dumps({"colour": "矿名"}))
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"][:2] == [
        "body",
        "mapping",
    ]
    mapping = {"part": "块号", "elevation_range": "高程"}
    pre = _post(client, data, "q.zip", mapping=json.dumps(mapping), dry_run="true").json()
    assert pre["encoding"] == "UTF-8" and pre["mapping"]["part"] == "块号"
    assert "part" not in pre["guessed"] and {"name", "licence_no"} <= set(pre["guessed"])
    assert pre["feature_count"] == 2 and pre["mine_count"] == 1 and pre["features"][0]["parts"] == 2
    r = _post(client, data, "q.zip", mapping=json.dumps(mapping))
    assert r.status_code == 201, r.text
    (m,) = r.json()["items"]
    assert m["name"] == "青山石灰岩矿" and m["licensed_area"]["type"] == "MultiPolygon"
    want = MultiPolygon([_ll(_block(hole=True)), _ll(_block(1000))])  # in block order
    assert shapely.equals_exact(
        shapely.normalize(shape(m["licensed_area"])), shapely.normalize(want), 1e-9
    )
    assert m["licensed_area"]["coordinates"][0][1]  # block 1 kept its hole, first
    assert m["part_elevations"] == [
        {"min_elevation_m": 100.0, "max_elevation_m": 250.0},
        {"min_elevation_m": 200.0, "max_elevation_m": 300.0},
    ]


def test_shapefile_without_prj_needs_crs(client: TestClient, tmp_path: Path) -> None:
    data = _shp_zip(
        tmp_path,
        [_block()],
        {k: v[:1] for k, v in GBK_COLS.items()},
        "GBK",
        ("shp", "shx", "dbf", "cpg"),
    )
    r = _post(client, data, "noprj.zip")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "crs"]
    ok = _post(client, data, "noprj.zip", crs="EPSG:4547")
    assert ok.status_code == 201, ok.text
    assert _same(shape(ok.json()["items"][0]["licensed_area"]), _ll(_block()), 1e-9)


def test_geopackage_multipolygon_with_holes_in_cgcs2000_geographic(
    client: TestClient, tmp_path: Path
) -> None:
    to_4490 = Transformer.from_crs("EPSG:4547", "EPSG:4490", always_xy=True)
    mp = MultiPolygon([_block(hole=True), _block(2000, hole=True)])
    geo = shapely.transform(mp, lambda xy: np.column_stack(to_4490.transform(xy[:, 0], xy[:, 1])))
    path = tmp_path / "licences.gpkg"
    cols = {
        "name": ["阳新金矿"],
        "licence_no": ["C4200002020"],
        "min_elevation_m": [-120.5],
        "max_elevation_m": [80.0],
        "vertical_datum": ["1985国家高程基准"],
    }
    arrays = [
        np.array(cols["name"], dtype=object),
        np.array(cols["licence_no"], dtype=object),
        np.array([-120.5]),
        np.array([80.0]),
        np.array(cols["vertical_datum"], dtype=object),
    ]
    ogr_write(
        str(path),
        np.array([shapely.to_wkb(geo)], dtype=object),
        arrays,
        list(cols),
        driver="GPKG",
        layer="矿区",
        crs="EPSG:4490",
        geometry_type="MultiPolygon",
    )
    r = _post(client, path.read_bytes(), "licences.gpkg")
    assert r.status_code == 201, r.text
    (m,) = r.json()["items"]
    assert (
        m["crs"] == "EPSG:4490"
        and m["name"] == "阳新金矿"
        and m["vertical_datum"] == "1985国家高程基准"
    )
    assert (m["min_elevation_m"], m["max_elevation_m"]) == (-120.5, 80.0)
    got = shape(m["licensed_area"])
    assert got.geom_type == "MultiPolygon" and [len(p.interiors) for p in got.geoms] == [1, 1]
    assert _same(_gk(got), mp, 1e-3)  # within 1 mm in GK metres


KML = """<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2" xmlns:gx="http://www.google.com/kml/ext/2.2">
<Document><name>采矿许可证范围图</name>
<Style id="licence"><LineStyle><color>ff0000ff</color><width>2</width></LineStyle></Style>
<Folder><name>矿区范围</name>
<Placemark><name>大冶铁矿</name><styleUrl>#licence</styleUrl>
<ExtendedData>
<Data name="许可证号"><value>C4200002011013120110001</value></Data>
<Data name="有效期止"><value>2030-12-31</value></Data>
<Data name="开采标高"><value>+320m至+180m</value></Data>
</ExtendedData>
<Polygon><tessellate>1</tessellate>
<outerBoundaryIs><LinearRing><coordinates>
114.95,30.08,0 114.96,30.08,0 114.96,30.09,0 114.95,30.09,0 114.95,30.08,0
</coordinates></LinearRing></outerBoundaryIs>
<innerBoundaryIs><LinearRing><coordinates>
114.953,30.083,0 114.955,30.083,0 114.955,30.085,0 114.953,30.083,0
</coordinates></LinearRing></innerBoundaryIs>
</Polygon></Placemark>
<Placemark><name>拐点1</name><Point><coordinates>114.95,30.08,0</coordinates></Point></Placemark>
</Folder></Document></kml>
"""
KML_AREA = Polygon(
    [(114.95, 30.08), (114.96, 30.08), (114.96, 30.09), (114.95, 30.09)],
    [[(114.953, 30.083), (114.955, 30.083), (114.955, 30.085)]],
)


def _kmz(kml: str) -> bytes:
    """A KMZ as Google Earth saves one."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("doc.kml", kml)
        zf.writestr("files/legend.png", b"\x89PNG\r\n\x1a\n")
    return buf.getvalue()


@pytest.mark.parametrize("kind", ["kml", "kmz"])
def test_kml_licence_drawing(client: TestClient, kind: str) -> None:
    data = KML.encode() if kind == "kml" else _kmz(KML)
    pre = _post(client, data, f"licence.{kind}", dry_run="true").json()
    assert pre["format"] == kind and pre["layers"] == ["矿区范围"] and pre["crs"] == "EPSG:4326"
    assert pre["feature_count"] == 1 and pre["skipped_features"] == 1  # the corner point
    assert pre["mapping"]["name"] == "Name" and pre["mapping"]["licence_no"] == "许可证号"
    r = _post(client, data, f"licence.{kind}")
    assert r.status_code == 201, r.text
    (m,) = r.json()["items"]
    assert (m["name"], m["licence_no"], m["valid_to"]) == (
        "大冶铁矿",
        "C4200002011013120110001",
        "2030-12-31",
    )
    assert (m["min_elevation_m"], m["max_elevation_m"]) == (180.0, 320.0)
    assert _same(shape(m["licensed_area"]), KML_AREA, 1e-12)


@pytest.mark.parametrize(
    "evil",
    [
        "<NetworkLink><Link><href>http://127.0.0.1:9/more.kml</href></Link></NetworkLink>",
        '<!DOCTYPE kml [<!ENTITY x SYSTEM "file:///etc/passwd">]>',
    ],
)
def test_kml_that_would_fetch_is_refused(client: TestClient, evil: str) -> None:
    kml = (
        KML.replace("<Document>", f"<Document>{evil}")
        if "Network" in evil
        else KML.replace("<kml ", f"{evil}<kml ", 1)
    )
    for data, name in ((kml.encode(), "x.kml"), (_kmz(kml), "x.kmz")):
        r = _post(client, data, name)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "file"], r.text
    assert _mines(client) == []


def _zip(members: dict[str, bytes]) -> bytes:
    """A zip of the given members."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def test_zip_bombs_traversal_and_corrupt_files_are_4xx(client: TestClient, tmp_path: Path) -> None:
    good = _shp_zip(tmp_path, [_block()], {k: v[:1] for k, v in GBK_COLS.items()}, "GBK")
    members = {
        i.filename: zipfile.ZipFile(io.BytesIO(good)).read(i)
        for i in zipfile.ZipFile(io.BytesIO(good)).infolist()
    }
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        for n, b in members.items():
            zf.writestr(n, b)
        with zf.open("padding.dbf", "w") as f:  # 300 MiB of zeros, ~300 KB zipped
            for _ in range(300):
                f.write(bytes(1 << 20))
    assert len(bomb.getvalue()) < 2_000_000
    many = _zip({**members, **{f"x/{i}.txt": b"" for i in range(250)}})
    escape = _zip(
        {**{n.split("/")[-1]: b for n, b in members.items()}, "../../etc/cron.d/licence.prj": b"x"}
    )
    absolute = _zip({"/srv/licence.shp": members["采矿权/licence.shp"]})
    truncated = _zip({**members, "采矿权/licence.shp": members["采矿权/licence.shp"][:150]})
    sqlite = b"SQLite format 3\x00" + bytes(4080)
    bad_kml = (
        b'<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark>'
    )
    for data, name in (
        (bomb.getvalue(), "bomb.zip"),
        (many, "many.zip"),
        (escape, "e.zip"),
        (absolute, "a.zip"),
        (truncated, "t.zip"),
        (sqlite, "x.gpkg"),
        (bad_kml, "x.kml"),
        (b"PK\x03\x04garbage", "g.zip"),
    ):
        r = _post(client, data, name)
        assert 400 <= r.status_code < 500, (name, r.status_code, r.text)
        detail = r.json()["detail"]
        assert detail[0]["loc"] == ["body", "file"], (name, detail)
        assert "pitwatch-import" not in r.text and "/tmp/" not in r.text, r.text
    assert _mines(client) == []
    assert _post(client, good, "good.zip").status_code == 201


def _export(client: TestClient, **q: str) -> bytes:
    """GET the export."""
    r = client.get("/api/v1/mines/export", headers=ADMIN, params=q)
    assert r.status_code == 200, r.text
    return r.content


@pytest.mark.parametrize("fmt,encoding", [("gpkg", "UTF-8"), ("shp", "GBK")])
def test_export_round_trip(client: TestClient, tmp_path: Path, fmt: str, encoding: str) -> None:
    mp = MultiPolygon([_block(hole=True), _block(2000)])
    path = tmp_path / "in.gpkg"
    arrays = [
        np.array(["大冶铁矿", "铜绿山铜矿"], dtype=object),
        np.array(["C42-001", "C42-002"], dtype=object),
        np.array(["2020-01-01", None], dtype=object),
        np.array(["2030-12-31", "2031-06-30"], dtype=object),
        np.array(["+320m至+180m", "+150m至-50m"], dtype=object),
    ]
    names = ["矿山名称", "许可证号", "有效期起", "有效期止", "开采标高"]
    wkb = np.array([shapely.to_wkb(mp), shapely.to_wkb(MultiPolygon([_block(5000)]))], dtype=object)
    ogr_write(
        str(path), wkb, arrays, names, driver="GPKG", crs="EPSG:4547", geometry_type="MultiPolygon"
    )
    first = _post(client, path.read_bytes(), "in.gpkg")
    assert first.status_code == 201, first.text
    zone = {
        "name": "炸药库",
        "description": "禁入",
        "area": shapely.geometry.mapping(_block(9000)),
        "crs": "EPSG:4547",
    }
    z = client.post(
        "/api/v1/restricted-zones",
        headers=ADMIN,
        json={**zone, "area": json.loads(json.dumps(zone["area"]))},
    )
    assert z.status_code == 201, z.text
    before = _mines(client)
    data = _export(client, format=fmt, encoding=encoding)
    out = tmp_path / "out"
    out.mkdir()
    if fmt == "gpkg":
        src = out / "x.gpkg"
        src.write_bytes(data)
    else:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            assert sorted(zf.namelist()) == sorted(
                f"{n}.{e}" for n in ("mines", "zones") for e in ("shp", "shx", "dbf", "prj", "cpg")
            )
            assert zf.read("mines.cpg").decode().strip().upper() in ("GBK", "CP936", "936")
            assert "大冶铁矿".encode("gbk") in zf.read("mines.dbf")
            zf.extractall(out)
        src = out / "mines.shp"
    assert sorted(str(n) for n, _ in pyogrio.list_layers(src if fmt == "gpkg" else out)) == [
        "mines",
        "zones",
    ]
    meta, _, geoms, values = ogr_read(src, layer="mines")
    assert meta["crs"] == "EPSG:4547"  # the licences' own CRS
    fields = dict(zip(meta["fields"], values, strict=True))
    assert list(fields["name"]) == ["大冶铁矿", "铜绿山铜矿"]
    elev_key = "min_elevation_m" if fmt == "gpkg" else "min_elev_m"
    assert list(fields[elev_key]) == [180.0, -50.0]
    got = shapely.from_wkb(geoms[0])
    assert _same(got, mp, 1e-3)  # the original GK coordinates within 1 mm
    zmeta, _, zgeoms, zvalues = ogr_read(src if fmt == "gpkg" else out / "zones.shp", layer="zones")
    assert list(zvalues[list(zmeta["fields"]).index("name")]) == ["炸药库"]
    zone_parts = shapely.get_parts(shapely.from_wkb(zgeoms[0]))  # a Shapefile says Polygon
    assert _same(MultiPolygon(list(zone_parts)), MultiPolygon([_block(9000)]), 1e-3)
    again = _post(
        client,
        data,
        f"export.{'gpkg' if fmt == 'gpkg' else 'zip'}",
        on_conflict="update",
        dry_run="true",
    )
    assert again.status_code == 200, again.text
    assert again.json()["layers"] == ["mines"] and not set(again.json()["guessed"]) - {
        "name",
        "licence_no",
        "valid_from",
        "valid_to",
        "min_elevation_m",
        "max_elevation_m",
        "vertical_datum",
        "part",
        "warning_band_m",
        "cross_border_radius_m",
    }
    r = _post(client, data, "export", on_conflict="update")
    assert r.status_code == 201, r.text
    assert sorted(r.json()["updated"]) == sorted(m["id"] for m in before)
    after = _mines(client)
    keys = (
        "name",
        "licence_no",
        "valid_from",
        "valid_to",
        "min_elevation_m",
        "max_elevation_m",
        "vertical_datum",
        "crs",
    )
    assert [{k: m[k] for k in keys} for m in after] == [{k: m[k] for k in keys} for m in before]
    for a, b in zip(after, before, strict=True):
        assert _same(_gk(shape(a["licensed_area"])), _gk(shape(b["licensed_area"])), 1e-3)


def test_export_needs_a_key_and_checks_its_query(client: TestClient) -> None:
    assert client.get("/api/v1/mines/export").status_code == 401
    made = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "gis", "scopes": ["read"]})
    reader = {"Authorization": f"Bearer {made.json()['key']}"}
    got = client.get("/api/v1/mines/export", headers=reader)
    assert got.status_code == 200 and got.content.startswith(b"SQLite format 3\x00")
    assert _post_as(client, reader, KML.encode(), "x.kml").status_code == 403
    bad = client.get("/api/v1/mines/export", headers=ADMIN, params={"crs": "EPSG:999999"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "crs"]
    empty = client.get("/api/v1/mines/export", headers=ADMIN, params={"format": "shp"})
    assert empty.status_code == 200 and empty.headers["content-type"] == "application/zip"


def test_geojson_with_chinese_columns_is_mapped(client: TestClient) -> None:
    ring = [list(p) for p in KML_AREA.exterior.coords]
    props = {"矿山名称": "大冶铁矿", "采矿许可证号": "C42-9", "有效期止": "2030年12月31日"}
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
        ],
    }
    r = _post(client, json.dumps(fc, ensure_ascii=False).encode(), "m.geojson")
    assert r.status_code == 201, r.text
    assert r.json()["format"] == "geojson" and r.json()["mapping"]["licence_no"] == "采矿许可证号"
    (m,) = r.json()["items"]
    assert (m["name"], m["licence_no"], m["valid_to"]) == ("大冶铁矿", "C42-9", "2030-12-31")


def _vrt(src: str, sql: str = "") -> bytes:
    """An OGR VRT that reads another data source (a server file, a URL, the app's DB)."""
    return (
        f'<OGRVRTDataSource><OGRVRTLayer name="m"><SrcDataSource>{src}</SrcDataSource>{sql}'
        "<GeometryType>wkbPolygon</GeometryType><LayerSRS>EPSG:4326</LayerSRS>"
        '<GeometryField encoding="WKT" field="wkt"/></OGRVRTLayer></OGRVRTDataSource>'
    ).encode()


def test_vrt_payloads_read_no_server_file_and_fetch_nothing(
    client: TestClient, tmp_path: Path
) -> None:
    import http.server
    import threading

    secret = tmp_path / "secret.csv"
    secret.write_text(
        'name,licence_no,wkt\nTOPSECRET,S1,"POLYGON((114 30,114.01 30,114.01 30.01,114 30))"\n'
    )
    hits: list[str] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            hits.append(self.path)
            self.send_response(404)
            self.end_headers()

        do_HEAD = do_GET  # noqa: N815

        def log_message(self, *a: Any) -> None:
            pass

    srv = http.server.HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    port = srv.server_address[1]
    sql = '<SrcSQL dialect="SQLITE">SELECT name, licence_no, wkt FROM secret</SrcSQL>'
    payloads = [
        _vrt(str(secret)),
        _vrt(f"CSV:{secret}", sql),
        _vrt(f"/vsicurl/http://127.0.0.1:{port}/internal/admin.csv"),
    ]
    try:
        for vrt in payloads:
            for data, name, form in (
                (vrt, "x.kml", {}),
                (vrt, "x.gpkg", {}),
                (vrt, "x.dat", {"format": "kml"}),
                (vrt, "x.dat", {"format": "gpkg"}),
                (_kmz(vrt.decode()), "x.kmz", {}),
                (b"SQLite format 3\x00" + vrt, "x.gpkg", {}),
                (b"\xef\xbb\xbf<?xml version='1.0'?><!-- kml -->" + vrt, "x.kml", {}),
            ):
                r = _post(client, data, name, dry_run="true", **form)
                assert r.status_code == 422, r.text
                assert r.json()["detail"][0]["loc"] == ["body", "file"], r.text
                assert "TOPSECRET" not in r.text
    finally:
        srv.shutdown()
    assert hits == [] and _mines(client) == []
    assert "OGR_VRT" not in pyogrio.list_drivers()  # the driver is gone from the process
    vrt_file = tmp_path / "direct.vrt"
    vrt_file.write_bytes(payloads[0])
    with pytest.raises(pyogrio.errors.DataSourceError):
        pyogrio.read_info(vrt_file)


def _corners(part: int, x0: float, extra: str) -> list[str]:
    """The corner-point CSV rows of one 600 m x 400 m block in EPSG:4547."""
    pts = [(x0, N0), (x0 + 600.1234, N0), (x0 + 600.1234, N0 + 400.5678), (x0, N0 + 400.5678)]
    return [f"Pit,{part},0,{i},{x:.4f},{y:.4f},{extra}" for i, (x, y) in enumerate(pts)]


@pytest.mark.parametrize("fmt", ["gpkg", "shp"])
def test_export_round_trip_keeps_block_elevations(client: TestClient, fmt: str) -> None:
    rows = _corners(1, E0, "+320m至+180m") + _corners(2, E0 + 1000, "+150m至-50m")
    csv = "\n".join(["mine,part,ring,point,x,y,开采标高", *rows]).encode()
    r = _post(client, csv, "a.csv", crs="EPSG:4547")
    assert r.status_code == 201, r.text
    mid = r.json()["items"][0]["id"]
    put = client.put(
        f"/api/v1/mines/{mid}",
        headers=ADMIN,
        json={"valid_from": "2020-01-02", "warning_band_m": 55, "cross_border_radius_m": 777},
    )
    assert put.status_code == 200, put.text
    before = client.get(f"/api/v1/mines/{mid}", headers=ADMIN).json()
    assert before["part_elevations"] == [
        {"min_elevation_m": 180.0, "max_elevation_m": 320.0},
        {"min_elevation_m": -50.0, "max_elevation_m": 150.0},
    ]
    data = _export(client, format=fmt)
    # wipe what the export must bring back, then import it over the mine
    wiped = client.put(
        f"/api/v1/mines/{mid}",
        headers=ADMIN,
        json={"part_elevations": None, "warning_band_m": 20, "cross_border_radius_m": 500},
    )
    assert wiped.status_code == 200, wiped.text
    again = _post(client, data, f"e.{'gpkg' if fmt == 'gpkg' else 'zip'}", on_conflict="update")
    assert again.status_code == 201, again.text
    after = client.get(f"/api/v1/mines/{mid}", headers=ADMIN).json()
    keys = ("part_elevations", "min_elevation_m", "max_elevation_m", "valid_from")
    assert {k: after[k] for k in keys} == {k: before[k] for k in keys}
    assert (after["warning_band_m"], after["cross_border_radius_m"]) == (55.0, 777.0)
    got, want = shape(after["licensed_area"]), shape(before["licensed_area"])
    assert got.geom_type == "MultiPolygon" and _same(_gk(got), _gk(want), 1e-3)


def _huge_ring(x: float) -> list[list[float]]:
    """A triangle near Daye with one longitude at `x`."""
    return [[114.0, 30.0], [x, 30.0], [114.01, 30.01], [114.0, 30.0]]


@pytest.mark.timeout(60)
def test_a_coordinate_far_off_earth_is_refused_not_hung(client: TestClient, tmp_path: Path) -> None:
    from app.geo import antimeridian
    from app.geo.errors import GeoError

    gj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "H", "licence_no": "H1"},
                "geometry": {"type": "Polygon", "coordinates": [_huge_ring(1e300)]},
            }
        ],
    }
    r = _post(client, json.dumps(gj).encode(), "a.geojson", dry_run="true")
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][:5] == ["body", "file", "features", 0, "licensed_area"]
    path = tmp_path / "huge.gpkg"
    _write(
        path,
        [Polygon(_huge_ring(1e300))],
        {"name": ["H"], "licence_no": ["H1"]},
        driver="GPKG",
        crs="EPSG:4326",
    )
    r = _post(client, path.read_bytes(), "huge.gpkg", dry_run="true")
    assert r.status_code == 422 and "licensed_area" in r.json()["detail"][0]["loc"], r.text
    with pytest.raises(GeoError):  # the pure cut bounds its own loop
        antimeridian.cut([[np.array(_huge_ring(1e300))]])
    assert _mines(client) == []


def test_too_many_features_are_refused_before_reading(client: TestClient, tmp_path: Path) -> None:
    from app.services.mine_file_guard import MAX_FEATURES

    n = MAX_FEATURES + 1
    path = tmp_path / "many.gpkg"
    _write(
        path,
        [_block(i * 700.0) for i in range(n)],
        {"name": [f"M{i}" for i in range(n)], "licence_no": [f"L{i}" for i in range(n)]},
        driver="GPKG",
        crs="EPSG:4547",
    )
    r = _post(client, path.read_bytes(), "many.gpkg", dry_run="true")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "file"], r.text
    assert str(MAX_FEATURES) in r.text


@pytest.mark.parametrize(
    "keep", [("shp", "shx", "dbf", "prj"), ("shp", "shx", "dbf", "prj", "cpg")]
)
def test_utf8_names_cut_mid_character_are_read(
    client: TestClient, tmp_path: Path, keep: tuple[str, ...]
) -> None:
    cols = {"矿山名称": ["大冶铁矿", "铜绿山"], "许可证号": ["C1", "C2"]}  # 12 bytes each
    data = _shp_zip(tmp_path, [_block(), _block(1000)], cols, "UTF-8", keep)
    r = _post(client, data, "a.zip", dry_run="true")
    assert r.status_code == 200, r.text
    j = r.json()
    assert j["encoding"] == "UTF-8" and j["columns"] == ["矿山名", "许可证"], j
    assert [f["name"] for f in j["features"]] == ["大冶铁矿", "铜绿山"]
    assert [f["licence_no"] for f in j["features"]] == ["C1", "C2"]


def test_gbk_export_refuses_what_gbk_cannot_write(client: TestClient, tmp_path: Path) -> None:
    name = "大冶铁矿😀𠀀"  # an emoji and a CJK extension B character: not in GBK
    gj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": name, "licence_no": "C1"},
                "geometry": shapely.geometry.mapping(_ll(_block())),
            }
        ],
    }
    assert _post(client, json.dumps(gj).encode(), "a.geojson").status_code == 201
    r = client.get(
        "/api/v1/mines/export", headers=ADMIN, params={"format": "shp", "encoding": "GBK"}
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "encoding"], r.text
    assert "GB18030" in r.text and name in r.text
    data = _export(client, format="shp", encoding="GB18030")
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert zf.read("mines.cpg").decode().strip().upper() == "GB18030"
        assert name.encode("gb18030") in zf.read("mines.dbf")
    again = _post(client, data, "e.zip", on_conflict="update", dry_run="true")
    assert again.status_code == 200 and again.json()["encoding"] == "GB18030", again.text
    assert again.json()["features"][0]["name"] == name


def test_only_known_encodings_and_one_field_per_column(client: TestClient, tmp_path: Path) -> None:
    cols = {"名称": ["大冶铁矿"], "证号": ["C1"]}
    data = _shp_zip(tmp_path, [_block()], cols, "GBK", ("shp", "shx", "dbf", "prj"))
    for enc, want in (
        ("ANSI 936", "CP936"),
        ("936", "CP936"),
        ("gb2312", "GBK"),
        ("GB18030", "GB18030"),
    ):
        r = _post(client, data, "a.zip", dry_run="true", encoding=enc)
        assert r.status_code == 200 and r.json()["encoding"] == want, r.text
        assert r.json()["features"][0]["name"] == "大冶铁矿"
    for enc in ("UTF-16", "unicode_escape", "idna", "rot13", "cp037"):
        r = _post(client, data, "a.zip", dry_run="true", encoding=enc)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "encoding"], enc
    buf = io.BytesIO(data)
    with zipfile.ZipFile(buf, "a") as zf:
        zf.writestr("采矿权/licence.cpg", "unicode_escape")
    r = _post(client, buf.getvalue(), "a.zip", dry_run="true")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "file"], r.text
    twice = json.dumps({"name": "名称", "licence_no": "名称"})
    r = _post(client, data, "a.zip", dry_run="true", mapping=twice)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "mapping"], r.text
