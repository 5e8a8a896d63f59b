"""OGC API - Features after review: point collections paged in SQL, extreme and last-day
datetimes, limit clamping, 400/404 for bad parameters, public_url links, encoded key names
in logs, bbox-crs limited to the collection's CRS."""

from __future__ import annotations

import logging
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event

from app.db.detection_models import Detection
from app.main import create_app
from app.services.log_redact import QueryKeyRedactor
from tests.conftest import ADMIN, make_settings
from tests.test_ogc_api import _get, _gk_mine
from tests.test_spatial_api import _camera

N = 250
LONS = (179.995, -179.995, 10.0)  # both sides of the antimeridian and far from it


def _detections(client: TestClient) -> list[dict[str, Any]]:
    """N located detections of one camera, newest first, as plain records."""
    cid = _camera(client)
    now = datetime.now(UTC).replace(microsecond=0)
    rows = [
        {
            "lon": LONS[i % 3] + (i % 7) * 1e-4,
            "lat": 10.0 + i * 1e-4,
            "at": now - timedelta(minutes=i),
        }
        for i in range(N)
    ]
    factory = client.app.state.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        for r in rows:
            d = Detection(
                camera_id=cid,
                captured_at=r["at"],
                cls="truck",
                bbox=[0, 0, 1, 1],
                ground_u=0.0,
                ground_v=0.0,
                pan=0.0,
                tilt=0.0,
                zoom=1.0,
                status="located",
                relation="inside",
                latitude=r["lat"],
                longitude=r["lon"],
            )
            s.add(d)
            s.flush()
            r["id"] = d.id
        s.commit()
    return rows


def _all_pages(client: TestClient, params: dict[str, str]) -> tuple[list[int], set[int]]:
    """Every feature id over the next links, and the numberMatched values seen."""
    url, ids, matched = "/ogc/collections/detections/items", [], set()
    while url:
        fc = _get(client, url, params=params if "?" not in url else None).json()
        ids += [f["id"] for f in fc["features"]]
        matched.add(fc["numberMatched"])
        url = next((ln["href"] for ln in fc["links"] if ln["rel"] == "next"), "")
    return ids, matched


def test_points_are_paged_and_counted_in_sql(client: TestClient) -> None:
    rows = _detections(client)
    statements: list[str] = []
    engine = client.app.state.engine  # type: ignore[attr-defined]

    def seen(_c: Any, _cur: Any, statement: str, *_: Any) -> None:
        statements.append(" ".join(statement.split()).lower())

    event.listen(engine, "before_cursor_execute", seen)
    try:
        ids, matched = _all_pages(client, {"limit": "40"})
        assert ids == sorted(r["id"] for r in rows) and matched == {N}
        # across the antimeridian: two lon ranges, as a plain test of the coordinates says
        bb = (179.99, 10.005, -179.99, 10.02)
        want = [
            r["id"]
            for r in rows
            if bb[1] <= r["lat"] <= bb[3] and (r["lon"] >= bb[0] or r["lon"] <= bb[2])
        ]
        assert 5 < len(want) < N
        ids, matched = _all_pages(client, {"limit": "7", "bbox": ",".join(map(str, bb))})
        assert ids == sorted(want) and matched == {len(want)}
        # a time interval: the rows captured in it
        lo, hi = rows[100]["at"], rows[20]["at"]
        when = f"{lo.isoformat()}/{hi.isoformat()}".replace("+00:00", "Z")
        ids, matched = _all_pages(client, {"limit": "30", "datetime": when})
        assert ids == sorted(r["id"] for r in rows[20:101]) and matched == {81}
    finally:
        event.remove(engine, "before_cursor_execute", seen)
    reads = [q for q in statements if "from detections" in q and "count(" not in q]
    assert reads and all(" limit " in q for q in reads), reads  # never the whole table
    assert any("count(" in q for q in statements)
    # limit above 1000 is 1000; an offset past the end (however large) is an empty page
    fc = _get(client, "/ogc/collections/detections/items", params={"limit": "5000"}).json()
    assert fc["numberReturned"] == N
    for offset in (N, 10**15, 10**30):
        r = _get(client, "/ogc/collections/detections/items", params={"offset": str(offset)})
        fc = r.json()
        assert fc["features"] == [] and fc["numberMatched"] == N
        assert not any(ln["rel"] == "next" for ln in fc["links"])


def test_limit_above_1000_is_1000(client: TestClient) -> None:
    rows = _detections(client)
    assert len(rows) == N
    r = _get(client, "/ogc/collections/mines/items", params={"limit": "1001"})
    assert r.json()["numberReturned"] == r.json()["numberMatched"]
    r = _get(client, "/ogc/collections/detections/items", params={"limit": str(10**40)})
    assert r.json()["numberReturned"] == N


EXTREMES = (
    "9999-12-31",
    "../9999-12-31",
    "9999-12-31/..",
    "0001-01-01",
    "0001-01-01T00:00:00+01:00/..",
    "../0001-01-01T00:00:00+01:00",
    "9999-12-31T23:59:59-05:00",
    "0001-01-01/9999-12-31",
)


@pytest.mark.parametrize("zone", [None, "Asia/Shanghai", "America/Los_Angeles"])
def test_extreme_datetimes_are_answered(db_url: str, tmp_path: Path, zone: str | None) -> None:
    with TestClient(create_app(make_settings(db_url, tmp_path, site_timezone=zone))) as c:
        mine = _gk_mine(c, 0)
        _detections(c)
        for cid in ("mines", "detections", "alarms", "incidents", "camera_footprints"):
            for when in EXTREMES:
                r = c.get(f"/ogc/collections/{cid}/items", headers=ADMIN, params={"datetime": when})
                assert r.status_code == 200, (cid, when, r.text)
        ids = {w: _mine_ids(c, w) for w in EXTREMES}
        assert mine["id"] not in ids["9999-12-31"] and mine["id"] in ids["../9999-12-31"]
        assert mine["id"] in ids["0001-01-01T00:00:00+01:00/.."]
        assert mine["id"] in ids["0001-01-01/9999-12-31"]
        assert mine["id"] not in ids["0001-01-01"]


def _mine_ids(c: TestClient, when: str) -> list[int]:
    r = _get(c, "/ogc/collections/mines/items", params={"datetime": when})
    return [f["id"] for f in r.json()["features"]]


def test_a_licence_holds_through_its_last_day_in_utc(client: TestClient) -> None:
    m = _gk_mine(client, 0)  # valid 2010-01-01 .. 2020-12-31
    assert _mine_ids(client, "2020-12-31T12:00:00Z") == [m["id"]]
    assert _mine_ids(client, "2020-12-31T23:59:59.999Z") == [m["id"]]
    assert _mine_ids(client, "2021-01-01T00:00:00Z") == []
    assert _mine_ids(client, "2020-12-31") == [m["id"]]
    assert _mine_ids(client, "2021-01-01") == []
    assert _mine_ids(client, "2009-12-31T23:59:59Z") == []
    assert _mine_ids(client, "2021-01-01T00:00:00Z/..") == []
    assert _mine_ids(client, "../2009-12-31") == []


def test_a_licence_day_is_the_sites_day(db_url: str, tmp_path: Path) -> None:
    """With PITWATCH_SITE_TIMEZONE=Asia/Shanghai (UTC+8) the last day ends 16:00 UTC."""
    with TestClient(
        create_app(make_settings(db_url, tmp_path, site_timezone="Asia/Shanghai"))
    ) as c:
        m = _gk_mine(c, 0)
        assert _mine_ids(c, "2020-12-31T15:59:59Z") == [m["id"]]
        assert _mine_ids(c, "2020-12-31T16:00:00Z") == []
        assert _mine_ids(c, "2009-12-31T16:00:00Z") == [m["id"]]  # first day, local
        assert _mine_ids(c, "2009-12-31T15:59:59Z") == []
        assert _mine_ids(c, "2021-01-01") == []  # a local day, from 16:00 UTC the day before


@pytest.mark.parametrize(
    ("path", "params", "status", "name"),
    [
        ("/ogc/collections/mines/items", {"f": "xml"}, 400, "f"),
        ("/ogc/collections/mines/items", {"limit": "0"}, 400, "limit"),
        ("/ogc/collections/mines/items", {"limit": "abc"}, 400, "limit"),
        ("/ogc/collections/mines/items", {"offset": "-1"}, 400, "offset"),
        ("/ogc/collections", {"f": "xml"}, 400, "f"),
        ("/ogc", {"f": "xml"}, 400, "f"),
        ("/ogc/collections/mines/items/abc", {}, 404, "feature_id"),
        ("/ogc/collections/mines/items/-1", {}, 404, "feature_id"),
        ("/ogc/collections/mines/items/1.5", {}, 404, "feature_id"),
        ("/api/v1/mines/abc", {}, 422, "mine_id"),  # outside /ogc: as before
    ],
)
def test_invalid_parameters_are_400_and_bad_ids_404(
    client: TestClient, path: str, params: dict[str, str], status: int, name: str
) -> None:
    r = client.get(path, headers=ADMIN, params=params)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, list) and detail[0]["loc"][-1] == name, detail
    assert set(detail[0]) == {"loc", "msg", "type"}


def test_links_use_the_public_url(db_url: str, tmp_path: Path) -> None:
    base = "https://gis.example.org/pitwatch"
    with TestClient(create_app(make_settings(db_url, tmp_path, public_url=base + "/"))) as c:
        _gk_mine(c, 0)
        _gk_mine(c, 1)
        hrefs = [ln["href"] for ln in _get(c, "/ogc").json()["links"]]
        page = _get(c, "/ogc/collections/mines/items", params={"limit": "1"}).json()
        hrefs += [ln["href"] for ln in page["links"]]
        cols = _get(c, "/ogc/collections").json()
        hrefs += [ln["href"] for col in cols["collections"] for ln in col["links"]]
        assert any(ln["rel"] == "next" for ln in page["links"])
        assert hrefs and all(h.startswith(base + "/") for h in hrefs), hrefs
        assert not any("testserver" in h or "//pitwatch" in h for h in hrefs)


@pytest.mark.parametrize(
    "query", ["%6bey=S3CR3T", "%6B%45%59=S3CR3T", "api%5Fkey=S3CR3T", "%74oken=S3CR3T"]
)
def test_log_redacts_percent_encoded_key_names(query: str) -> None:
    rec = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5", "GET", f"/ogc/collections?f=json&{query}&limit=5", "1.1", 200),
        None,
    )
    assert QueryKeyRedactor().filter(rec)
    line = rec.getMessage()
    assert "S3CR3T" not in line and "=***&limit=5" in line and "f=json" in line


@pytest.mark.parametrize(
    "crs",
    ["EPSG:4979", "EPSG:4978", "EPSG:5773", "EPSG:7405", "EPSG:3857"],  # 3D, geocentric,
)  # vertical, compound, and a 2D CRS the collection does not list
def test_bbox_crs_must_be_one_the_collection_lists(client: TestClient, crs: str) -> None:
    _gk_mine(client, 0)
    r = client.get(
        "/ogc/collections/mines/items",
        headers=ADMIN,
        params={"bbox": "0,0,1,1", "bbox-crs": crs},
    )
    assert r.status_code == 400, r.text
    assert [d["loc"][-1] for d in r.json()["detail"]] == ["bbox-crs"]


def test_extent_of_a_licence_across_the_antimeridian(client: TestClient) -> None:
    """Minx > maxx (OGC API - Features 7.14.4), not the whole longitude range."""

    def sq(x0: float, x1: float) -> list[list[list[float]]]:
        return [[[x0, -16.5], [x1, -16.5], [x1, -16.49], [x0, -16.49], [x0, -16.5]]]

    area = {"type": "MultiPolygon", "coordinates": [sq(179.99, 180.0), sq(-180.0, -179.99)]}
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={"name": "Fiji", "licence_no": "FJ-1", "licensed_area": area},
    )
    assert r.status_code == 201, r.text
    mine_id = r.json()["id"]
    (bbox,) = _get(client, "/ogc/collections/mines").json()["extent"]["spatial"]["bbox"]
    assert bbox == pytest.approx([179.99, -16.5, -179.99, -16.49], abs=1e-9)
    # and the items of a bbox across the antimeridian hold it
    r = _get(client, "/ogc/collections/mines/items", params={"bbox": "179.995,-17,-179.995,-16"})
    assert [f["id"] for f in r.json()["features"]] == [mine_id]
