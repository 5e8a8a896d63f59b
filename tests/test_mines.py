"""Mines and restricted zones: CRUD, CRS handling, strict validation, import."""

from __future__ import annotations

import io
import json

import pytest
from fastapi.testclient import TestClient
from pyproj import Transformer

from tests.conftest import ADMIN

# A licence near Ganzhou, Jiangxi: a 600 m x 400 m block with a 100 m square hole.
LON0, LAT0 = 114.30, 25.80


def _gk_block(epsg: int = 4547, prefix: bool = False) -> tuple[list, list]:
    """The block's rings in CGCS2000 Gauss-Krüger and in WGS84."""
    to_gk = Transformer.from_crs(4326, 4547, always_xy=True)
    to_ll = Transformer.from_crs(4547, 4326, always_xy=True)
    e0, n0 = to_gk.transform(LON0, LAT0)
    shell = [(e0, n0), (e0 + 600, n0), (e0 + 600, n0 + 400), (e0, n0 + 400), (e0, n0)]
    hole = [
        (e0 + 100, n0 + 100),
        (e0 + 100, n0 + 200),
        (e0 + 200, n0 + 200),
        (e0 + 200, n0 + 100),
        (e0 + 100, n0 + 100),
    ]
    add = 38_000_000 if prefix else 0
    gk = [[[x + add, y] for x, y in ring] for ring in (shell, hole)]
    ll = [[list(to_ll.transform(x, y)) for x, y in ring] for ring in (shell, hole)]
    return gk, ll


def _mine(area: dict, crs: str = "EPSG:4326", **kw: object) -> dict:
    """A mine body."""
    return {
        "name": "Ganzhou rare-earth pit",
        "licence_no": "C3607002010",
        "licensed_area": area,
        "crs": crs,
        "valid_from": "2020-01-01",
        "valid_to": "2030-12-31",
        **kw,
    }


def _assert_same_rings(got: list, want: list, tol: float = 1e-7) -> None:
    """Rings equal to within `tol` degrees."""
    assert len(got) == len(want)
    for rg, rw in zip(got, want, strict=True):
        assert len(rg) == len(rw)
        for pg, pw in zip(rg, rw, strict=True):
            assert abs(pg[0] - pw[0]) < tol and abs(pg[1] - pw[1]) < tol


@pytest.mark.parametrize(
    ("crs", "prefix"),
    [("EPSG:4547", False), ("EPSG:4547", True), ("EPSG:4526", False), ("EPSG:4526", True)],
)
def test_gauss_kruger_with_and_without_zone_prefix(
    client: TestClient, crs: str, prefix: bool
) -> None:
    gk, ll = _gk_block(prefix=prefix)
    r = client.post(
        "/api/v1/mines", headers=ADMIN, json=_mine({"type": "Polygon", "coordinates": gk}, crs)
    )
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["crs"] == crs
    _assert_same_rings(body["licensed_area"]["coordinates"], ll)
    assert body["area_m2"] == pytest.approx(600 * 400 - 100 * 100, rel=2e-3)
    assert body["licence_valid_today"] is True


def test_zone_prefix_mismatch_is_422(client: TestClient) -> None:
    gk, _ = _gk_block()
    wrong = [[[x + 39_000_000, y] for x, y in ring] for ring in gk]  # zone 39 is CM 117E
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json=_mine({"type": "Polygon", "coordinates": wrong}, "EPSG:4547"),
    )
    assert r.status_code == 422
    assert "zone prefix 39" in r.json()["detail"][0]["msg"]


def test_crud_and_pagination(client: TestClient) -> None:
    _, ll = _gk_block()
    ids = []
    for i in range(5):
        r = client.post(
            "/api/v1/mines",
            headers=ADMIN,
            json=_mine(
                {"type": "Polygon", "coordinates": ll}, licence_no=f"L-{i}", name=f"mine {i}"
            ),
        )
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    page1 = client.get("/api/v1/mines?limit=2", headers=ADMIN).json()
    page2 = client.get(f"/api/v1/mines?limit=2&cursor={page1['next_cursor']}", headers=ADMIN).json()
    page3 = client.get(f"/api/v1/mines?limit=2&cursor={page2['next_cursor']}", headers=ADMIN).json()
    seen = [m["id"] for p in (page1, page2, page3) for m in p["items"]]
    assert seen == ids and page3["next_cursor"] is None
    assert [
        m["name"] for m in client.get("/api/v1/mines?q=mine 3", headers=ADMIN).json()["items"]
    ] == ["mine 3"]

    r = client.put(
        f"/api/v1/mines/{ids[0]}",
        headers=ADMIN,
        json={"valid_to": "2021-06-30", "warning_band_m": 35},
    )
    assert r.status_code == 200, r.text
    assert r.json()["licence_valid_today"] is False and r.json()["warning_band_m"] == 35
    assert r.json()["name"] == "mine 0"  # untouched fields stay
    assert (
        client.put(
            f"/api/v1/mines/{ids[0]}", headers=ADMIN, json={"valid_from": "2022-01-01"}
        ).status_code
        == 422
    )  # after valid_to
    assert (
        client.put(f"/api/v1/mines/{ids[1]}", headers=ADMIN, json={"licence_no": "L-2"}).status_code
        == 409
    )
    assert (
        client.post(
            "/api/v1/mines",
            headers=ADMIN,
            json=_mine({"type": "Polygon", "coordinates": ll}, licence_no="L-4"),
        ).status_code
        == 409
    )
    assert client.delete(f"/api/v1/mines/{ids[0]}", headers=ADMIN).status_code == 204
    assert client.get(f"/api/v1/mines/{ids[0]}", headers=ADMIN).status_code == 404
    actions = [e["action"] for e in client.get("/api/v1/audit", headers=ADMIN).json()["items"]]
    assert actions[0] == "mine.delete" and actions.count("mine.create") == 5


SQUARE = [[114.3, 25.8], [114.31, 25.8], [114.31, 25.81], [114.3, 25.81], [114.3, 25.8]]


@pytest.mark.parametrize(
    ("area", "crs", "needle", "loc_tail"),
    [
        (
            {
                "type": "Polygon",
                "coordinates": [
                    [[114.3, 25.8], [114.31, 25.81], [114.31, 25.8], [114.3, 25.81], [114.3, 25.8]]
                ],
            },
            "EPSG:4326",
            "self-intersection at (114.305",
            [],
        ),
        (
            {"type": "Polygon", "coordinates": [[[114.3, 25.8], [114.31, 25.8], [114.3, 25.8]]]},
            "EPSG:4326",
            "at least 3 distinct corners",
            ["coordinates", 0],
        ),
        (
            {"type": "Polygon", "coordinates": [SQUARE[:-1]]},
            "EPSG:4326",
            "not closed",
            ["coordinates", 0],
        ),
        (
            {
                "type": "Polygon",
                "coordinates": [
                    SQUARE,
                    [[114.4, 25.9], [114.41, 25.9], [114.41, 25.91], [114.4, 25.9]],
                ],
            },
            "EPSG:4326",
            "hole lies outside shell",
            [],
        ),
        (
            {
                "type": "Polygon",
                "coordinates": [
                    [[530086, 2854711], [530686, 2854711], [530686, 2855111], [530086, 2854711]]
                ],
            },
            "EPSG:4326",
            "not a place on Earth",
            ["coordinates", 0, 0],
        ),
        ({"type": "Polygon", "coordinates": [SQUARE]}, "EPSG:999999", "unknown CRS", ["crs"]),
        (
            {
                "type": "MultiPolygon",
                "coordinates": [[SQUARE], [[[1, 2], [3, "x"], [1, 5], [1, 2]]]],
            },
            "EPSG:4326",
            "must hold numbers",
            ["coordinates", 1, 0, 1],
        ),
    ],
)
def test_invalid_areas_are_422_and_say_where(
    client: TestClient, area: dict, crs: str, needle: str, loc_tail: list
) -> None:
    r = client.post("/api/v1/mines", headers=ADMIN, json=_mine(area, crs))
    assert r.status_code == 422, r.text
    err = r.json()["detail"][0]
    assert needle in err["msg"]
    expected = ["body", "crs"] if loc_tail == ["crs"] else ["body", "licensed_area", *loc_tail]
    assert err["loc"][: len(expected)] == expected
    assert client.get("/api/v1/mines", headers=ADMIN).json()["items"] == []


def test_geojson_import(client: TestClient) -> None:
    gk, ll = _gk_block(prefix=True)
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {
                    "name": f"M{i}",
                    "licence_no": f"GZ-{i}",
                    "valid_to": "2019-12-31" if i == 2 else "2031-01-01",
                    "cross_border_radius_m": 300,
                },
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[x + 1000 * i, y] for x, y in ring] for ring in gk],
                },
            }
            for i in range(3)
        ],
    }
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4547"},
        files={"file": ("m.geojson", io.BytesIO(json.dumps(fc).encode()), "application/json")},
    )
    assert r.status_code == 201, r.text
    body = r.json()
    assert len(body["created"]) == 3 and body["updated"] == []
    _assert_same_rings(body["items"][0]["licensed_area"]["coordinates"], ll)
    assert [m["licence_valid_today"] for m in body["items"]] == [True, True, False]
    assert body["items"][1]["cross_border_radius_m"] == 300
    again = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4547"},
        files={"file": ("m.geojson", io.BytesIO(json.dumps(fc).encode()), "x")},
    )
    assert again.status_code == 409
    upd = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4547", "on_conflict": "update"},
        files={"file": ("m.geojson", io.BytesIO(json.dumps(fc).encode()), "x")},
    )
    assert upd.status_code == 201 and sorted(upd.json()["updated"]) == sorted(body["created"])
    assert len(client.get("/api/v1/mines", headers=ADMIN).json()["items"]) == 3


def _csv(rows: list[str], header: str = "mine,licence_no,ring,point,x,y,valid_to") -> io.BytesIO:
    """A CSV upload."""
    return io.BytesIO(("\n".join([header, *rows]) + "\n").encode())


def test_csv_corner_points_with_hole_and_surveyor_axis_order(client: TestClient) -> None:
    gk, ll = _gk_block(prefix=True)
    rows = [
        f"Pit A,GZ-A,{r},{p},{x:.3f},{y:.3f},2030-01-01"
        for r, ring in enumerate(gk)
        for p, (x, y) in enumerate(ring[:-1])
    ]
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4547"},
        files={"file": ("corners.csv", _csv(rows), "text/csv")},
    )
    assert r.status_code == 201, r.text
    _assert_same_rings(r.json()["items"][0]["licensed_area"]["coordinates"], ll, 1e-6)
    # surveyors write X = northing, Y = easting
    swapped = [
        f"Pit B,GZ-B,{r},{p},{y:.3f},{x:.3f},2030-01-01"
        for r, ring in enumerate(gk)
        for p, (x, y) in enumerate(ring[:-1])
    ]
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4526", "xy_order": "northing_easting"},
        files={"file": ("corners.csv", _csv(swapped), "text/csv")},
    )
    assert r.status_code == 201, r.text
    _assert_same_rings(r.json()["items"][0]["licensed_area"]["coordinates"], ll, 1e-6)


def test_csv_import_is_all_or_nothing(client: TestClient) -> None:
    gk, _ = _gk_block()
    good = [f"Good,G-1,0,{p},{x},{y}," for p, (x, y) in enumerate(gk[0][:-1])]
    bowtie = [
        f"Bad,B-1,0,{p},{x},{y},"
        for p, (x, y) in enumerate([gk[0][0], gk[0][2], gk[0][1], gk[0][3]])
    ]
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4547"},
        files={"file": ("c.csv", _csv(good + bowtie), "text/csv")},
    )
    assert r.status_code == 422
    assert "self-intersection" in r.json()["detail"][0]["msg"]
    assert "mine Bad" in r.json()["detail"][0]["loc"]
    assert client.get("/api/v1/mines", headers=ADMIN).json()["items"] == []
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": "EPSG:4547"},
        files={"file": ("c.csv", _csv(["Good,G-1,0,zero,1,2,"]), "text/csv")},
    )
    assert r.status_code == 422 and "row 2" in r.json()["detail"][0]["loc"]


def test_restricted_zone_crud(client: TestClient) -> None:
    r = client.post(
        "/api/v1/restricted-zones",
        headers=ADMIN,
        json={
            "name": "Water source protection area",
            "area": {"type": "Polygon", "coordinates": [SQUARE]},
        },
    )
    assert r.status_code == 201, r.text
    zid = r.json()["id"]
    assert r.json()["area_m2"] == pytest.approx(1003.7 * 1112.0, rel=0.01)
    r = client.put(
        f"/api/v1/restricted-zones/{zid}", headers=ADMIN, json={"description": "no entry"}
    )
    assert r.json()["description"] == "no entry" and r.json()["name"].startswith("Water")
    bad = client.put(
        f"/api/v1/restricted-zones/{zid}",
        headers=ADMIN,
        json={"area": {"type": "Polygon", "coordinates": [SQUARE[:3]]}},
    )
    assert bad.status_code == 422
    assert client.get(f"/api/v1/restricted-zones/{zid}", headers=ADMIN).json()[
        "area_m2"
    ] == pytest.approx(r.json()["area_m2"])
    assert len(client.get("/api/v1/restricted-zones", headers=ADMIN).json()["items"]) == 1
    assert client.delete(f"/api/v1/restricted-zones/{zid}", headers=ADMIN).status_code == 204
    assert client.get(f"/api/v1/restricted-zones/{zid}", headers=ADMIN).status_code == 404
