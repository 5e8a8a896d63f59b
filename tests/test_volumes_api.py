"""GET /mines/{id}/volumes and its difference map, on both databases, with real GeoTIFFs.

Survey patches are uploaded as DEMs and made patches of the base by setting base_dem_id
and surveyed_at in the database (the data model alone, not the survey upload route).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from functools import cache

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import CRS, Transformer
from sqlalchemy import create_engine, text

from tests.conftest import ADMIN
from tests.geo.volume_scene import (
    DEPTH,
    LICENCE_UTM,
    UTM,
    X0,
    Y0,
    areal_scale,
    below_floor_truth,
    dug,
    foreign_tiff,
    terrain,
    utm_tiff,
)

API = "/api/v1"
HALF = 20 * 60 * DEPTH  # projected m³ of each half of the box


def _dem(client: TestClient, name: str, data: bytes) -> int:
    """Upload a GeoTIFF as a DEM; its id."""
    r = client.post(
        f"{API}/dems", headers=ADMIN, data={"name": name}, files={"file": (f"{name}.tif", data)}
    )
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _sql(db_url: str, stmt: str, **params: object) -> None:
    """Run one statement on the test database."""
    eng = create_engine(db_url)
    with eng.begin() as c:
        c.execute(text(stmt), params)
    eng.dispose()


def _patch(db_url: str, dem_id: int, base_id: int, when: str) -> None:
    """Make a DEM a survey patch of a base, flown at `when`."""
    at = datetime.fromisoformat(when).replace(tzinfo=UTC)
    _sql(db_url, "UPDATE dems SET base_dem_id = :b, surveyed_at = :t WHERE id = :i",
         b=base_id, t=at, i=dem_id)  # fmt: skip


def _mine(client: TestClient, licence_no: str = "V-1", radius: float = 200.0) -> int:
    """The licence rectangle as a mine in WGS84."""
    t = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
    ring = [list(t.transform(x, y)) for x, y in LICENCE_UTM.exterior.coords]
    body = {
        "name": "pit",
        "licence_no": licence_no,
        "licensed_area": {"type": "Polygon", "coordinates": [ring]},
        "cross_border_radius_m": radius,
    }
    r = client.post(f"{API}/mines", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


@cache
def _tiffs() -> tuple[bytes, bytes, bytes]:
    """The scene's three GeoTIFFs (built once per run)."""
    return (
        utm_tiff(terrain, 5.0),
        utm_tiff(dug, 5.0, 700.0, X0 + 200, Y0 - 200),
        foreign_tiff(dug, CRS.from_epsg(4547), 1.0),
    )


@pytest.fixture
def scene(client: TestClient, db_url: str) -> dict[str, int]:
    """A base DEM (5 m UTM), a grid-aligned patch dug in March, one in EPSG:4547 at 1 m
    dug in June (the same box), and a mine with a floor at 299 m."""
    tiffs = _tiffs()
    base, march, june = (
        _dem(client, n, t) for n, t in zip(("base", "march", "june"), tiffs, strict=True)
    )
    _patch(db_url, march, base, "2026-03-01T00:00:00")
    _patch(db_url, june, base, "2026-06-01T00:00:00")
    mine = _mine(client)
    _sql(db_url, "UPDATE mines SET min_elevation_m = 299.0 WHERE id = :i", i=mine)
    return {"base": base, "march": march, "june": june, "mine": mine}


def test_volumes_grid_aligned_against_analytic(client: TestClient, scene: dict[str, int]) -> None:
    q = f"before={scene['base']}&after={scene['march']}"
    r = client.get(f"{API}/mines/{scene['mine']}/volumes?{q}", headers=ADMIN)
    assert r.status_code == 200, r.text
    body = r.json()
    k = areal_scale()
    assert body["before"]["dem_id"] == scene["base"] and body["before"]["surveyed_at"] is None
    assert body["after"]["dem_id"] == scene["march"]
    assert body["after"]["surveyed_at"].startswith("2026-03-01")
    assert body["resolution_m"] == 5.0 and body["noise_threshold_m"] == 0.5
    assert body["inside"]["cut_m3"] == pytest.approx(HALF / k, rel=0.01)
    assert body["outside"]["cut_m3"] == pytest.approx(HALF / k, rel=0.01)
    assert body["inside"]["fill_m3"] == 0 and body["outside"]["fill_m3"] == 0
    assert body["below_floor"]["cut_m3"] == pytest.approx(below_floor_truth(299.0), rel=0.01)
    assert body["floor_m"] == 299.0 and body["part_floors_m"] == [299.0]
    # the difference map: decodes, red on the cut, bounds in the header as in the JSON
    png = client.get(body["png"], headers=ADMIN)
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert json.loads(png.headers["X-Bounds-WGS84"]) == body["png_bounds_wgs84"]
    img = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_UNCHANGED)
    red = (img[..., 2] > 200) & (img[..., 0] < 60) & (img[..., 1] < 60) & (img[..., 3] > 200)
    # 40 m x 60 m at about 5 m per pixel: some 96 pixels, less the outline drawn across it
    assert 30 <= int(red.sum()) <= 110
    assert float(png.headers["X-Scale-M"]) == pytest.approx(DEPTH, rel=1e-3)


def test_defaults_newest_patch_over_second_newest(
    client: TestClient, scene: dict[str, int]
) -> None:
    body = client.get(f"{API}/mines/{scene['mine']}/volumes", headers=ADMIN).json()
    assert body["after"]["dem_id"] == scene["june"]
    assert body["before"]["dem_id"] == scene["march"]  # the second newest layer
    assert body["crs"].startswith("CGCS2000") and body["resolution_m"] == pytest.approx(1.0)
    # both dug the same box: nothing moved between them but the 5 m box's bilinear edges
    # (cut on one side of each edge, as much fill on the other)
    inside = body["inside"]
    assert inside["cut_m3"] < 0.1 * HALF and inside["fill_m3"] < 0.1 * HALF
    assert abs(inside["cut_m3"] - inside["fill_m3"]) < 0.01 * HALF
    # with only `after` given, before is the next older layer: the base
    q = f"after={scene['june']}&before={scene['base']}"
    cross = client.get(f"{API}/mines/{scene['mine']}/volumes?{q}", headers=ADMIN).json()
    only_before = f"before={scene['base']}"
    newest = client.get(f"{API}/mines/{scene['mine']}/volumes?{only_before}", headers=ADMIN)
    assert newest.json()["after"]["dem_id"] == scene["june"]
    k = areal_scale()
    assert cross["inside"]["cut_m3"] == pytest.approx(HALF / k, rel=0.05)
    assert cross["outside"]["cut_m3"] == pytest.approx(HALF / k, rel=0.05)
    assert cross["below_floor"]["cut_m3"] == pytest.approx(below_floor_truth(299.0), rel=0.05)
    only_after = client.get(
        f"{API}/mines/{scene['mine']}/volumes?after={scene['march']}", headers=ADMIN
    ).json()
    assert only_after["before"]["dem_id"] == scene["base"]


def test_figures_follow_the_mine(client: TestClient, scene: dict[str, int], db_url: str) -> None:
    url = f"{API}/mines/{scene['mine']}/volumes?before={scene['base']}&after={scene['march']}"
    first = client.get(url, headers=ADMIN).json()
    assert client.get(url, headers=ADMIN).json() == first  # cached, the same
    r = client.put(f"{API}/mines/{scene['mine']}", headers=ADMIN, json={"cross_border_radius_m": 5})
    assert r.status_code == 200, r.text
    narrow = client.get(url, headers=ADMIN).json()
    assert narrow["outside"]["area_m2"] < first["outside"]["area_m2"] / 10
    assert narrow["outside"]["cut_m3"] < first["outside"]["cut_m3"] / 2  # the box reaches 20 m
    _sql(db_url, "UPDATE mines SET min_elevation_m = NULL WHERE id = :i", i=scene["mine"])
    client.put(f"{API}/mines/{scene['mine']}", headers=ADMIN, json={"cross_border_radius_m": 200})
    assert client.get(url, headers=ADMIN).json()["below_floor"] is None


def _detail(r: object) -> object:
    """The error detail."""
    return r.json()["detail"]  # type: ignore[attr-defined]


def test_bad_layers_are_named(client: TestClient, scene: dict[str, int], db_url: str) -> None:
    m = scene["mine"]
    url = f"{API}/mines/{m}/volumes"
    r = client.get(f"{url}?before=999&after={scene['march']}", headers=ADMIN)
    assert r.status_code == 404 and "(before)" in _detail(r)
    r = client.get(f"{url}?before={scene['base']}&after=999", headers=ADMIN)
    assert r.status_code == 404 and "(after)" in _detail(r)
    other = _dem(client, "other base", utm_tiff(terrain, 10.0))  # another stack over the mine
    r = client.get(f"{url}?before={scene['base']}&after={other}", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "after"]
    far = _dem(client, "far", utm_tiff(terrain, 10.0, 500.0, X0 + 50_000, Y0))
    _patch(db_url, far, scene["base"], "2026-07-01T00:00:00")
    r = client.get(f"{url}?before={far}&after={scene['june']}", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "before"]
    assert "does not cover" in _detail(r)[0]["msg"]
    r = client.get(f"{url}?before={scene['june']}&after={scene['march']}", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "before"]
    r = client.get(f"{url}?before={scene['march']}&after={scene['march']}", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "after"]
    r = client.get(f"{url}?after={scene['base']}", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "before"]
    r = client.get(f"{url}?noise_m=-1", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "noise_m"]
    r = client.get(f"{url}?before=abc", headers=ADMIN)
    assert r.status_code == 422 and _detail(r)[0]["loc"] == ["query", "before"]
    assert client.get(f"{API}/mines/9999/volumes", headers=ADMIN).status_code == 404
    assert client.get(f"{API}/mines/9999/volumes.png", headers=ADMIN).status_code == 404
    lonely = _mine(client, "V-2")
    _sql(db_url, "UPDATE dems SET base_dem_id = NULL, surveyed_at = NULL")
    r = client.get(f"{API}/mines/{lonely}/volumes", headers=ADMIN)
    assert r.status_code == 404 and "no survey patch" in _detail(r)


def test_read_scope(client: TestClient, scene: dict[str, int]) -> None:
    def key(scopes: list[str]) -> dict[str, str]:
        r = client.post(f"{API}/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
        return {"Authorization": f"Bearer {r.json()['key']}"}

    url = f"{API}/mines/{scene['mine']}/volumes"
    assert client.get(url).status_code == 401
    assert client.get(url, headers=key(["ingest"])).status_code == 403
    assert client.get(f"{url}.png", headers=key(["ingest"])).status_code == 403
    assert client.get(url, headers=key(["read"])).status_code == 200
    assert client.get(f"{url}.png", headers=key(["read"])).status_code == 200
