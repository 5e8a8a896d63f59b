"""Cameras: placement on the DEM, heights, monitored mines, updates."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from pyproj import Transformer

from tests.conftest import ADMIN, DEMS, upload_dem


def _cam(dem_id: int, lat: float, lon: float, **kw: object) -> dict:
    """A camera body."""
    return {
        "name": "Tower 1",
        "latitude": lat,
        "longitude": lon,
        "image_width": 1920,
        "image_height": 1080,
        "dem_id": dem_id,
        **kw,
    }


def _file_height(name: str, lon: float, lat: float) -> tuple[float, float]:
    """Range of the four source cells around a point, read straight from the file."""
    with rasterio.open(DEMS / name) as src:
        x, y = Transformer.from_crs(4326, src.crs.to_wkt(), always_xy=True).transform(lon, lat)
        r, c = src.index(x, y)
        win = src.read(1)[r - 1 : r + 2, c - 1 : c + 2].astype(float)
    return float(win.min()), float(win.max())


def test_camera_stands_on_the_dem(client: TestClient) -> None:
    dem = upload_dem(client, "small_30m_utm17s.tif")
    lat, lon = -9.6365, -78.2995
    r = client.post(
        "/api/v1/cameras", headers=ADMIN, json=_cam(dem["id"], lat, lon, mast_height_m=35)
    )
    assert r.status_code == 201, r.text
    cam = r.json()
    lo, hi = _file_height("small_30m_utm17s.tif", lon, lat)
    assert lo - 0.01 <= cam["ground_height_m"] <= hi + 0.01
    assert cam["effective_height_m"] == pytest.approx(cam["ground_height_m"] + 35)
    # switching to an absolute height drops the mast height
    r = client.put(f"/api/v1/cameras/{cam['id']}", headers=ADMIN, json={"height_m": 1500})
    assert r.status_code == 200, r.text
    assert r.json()["mast_height_m"] is None and r.json()["effective_height_m"] == 1500
    assert (
        client.put(f"/api/v1/cameras/{cam['id']}", headers=ADMIN, json={"name": None}).json()[
            "name"
        ]
        == "Tower 1"
    )


def test_camera_placement_errors(client: TestClient) -> None:
    dem = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    # find a no-data cell of the stored grid and aim a camera at its centre
    with rasterio.open(DEMS / "aletsch_aster_25m_epsg21781.tif") as src:
        band = src.read(1)
        rows, cols = np.nonzero(band == 0)
        i = len(rows) // 2
        x, y = src.xy(rows[i], cols[i])
        lon, lat = Transformer.from_crs(src.crs.to_wkt(), 4326, always_xy=True).transform(x, y)
    r = client.post(
        "/api/v1/cameras", headers=ADMIN, json=_cam(dem["id"], lat, lon, mast_height_m=5)
    )
    assert r.status_code == 422 and "no-data" in r.json()["detail"][0]["msg"]
    r = client.post(
        "/api/v1/cameras", headers=ADMIN, json=_cam(dem["id"], 30.0, 114.0, mast_height_m=5)
    )
    assert r.status_code == 422 and "outside DEM" in r.json()["detail"][0]["msg"]
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json=_cam(dem["id"], 46.45, 8.03, mast_height_m=5, height_m=3000),
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "height_m"]
    r = client.post("/api/v1/cameras", headers=ADMIN, json=_cam(dem["id"], 46.45, 8.03))
    assert r.status_code == 422
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json=_cam(dem["id"], 46.45, 8.03, height_m=3000, mine_ids=[77]),
    )
    assert r.status_code == 422 and "[77]" in r.json()["detail"][0]["msg"]
    r = client.post("/api/v1/cameras", headers=ADMIN, json=_cam(999, 46.45, 8.03, height_m=3000))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "dem_id"]
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json=_cam(dem["id"], 46.45, 8.03, height_m=3000, image_width=-1),
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "image_width"]
    assert client.get("/api/v1/cameras", headers=ADMIN).json()["items"] == []


def test_camera_monitors_mines(client: TestClient) -> None:
    dem = upload_dem(client, "small_30m_utm17s.tif")
    sq = [[-78.30, -9.64], [-78.295, -9.64], [-78.295, -9.635], [-78.30, -9.635], [-78.30, -9.64]]
    mids = []
    for i in range(2):
        r = client.post(
            "/api/v1/mines",
            headers=ADMIN,
            json={
                "name": f"m{i}",
                "licence_no": f"P-{i}",
                "licensed_area": {"type": "Polygon", "coordinates": [sq]},
            },
        )
        mids.append(r.json()["id"])
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json=_cam(dem["id"], -9.6365, -78.2995, mast_height_m=20, mine_ids=mids),
    )
    assert r.status_code == 201 and r.json()["mine_ids"] == sorted(mids)
    cid = r.json()["id"]
    r = client.put(f"/api/v1/cameras/{cid}", headers=ADMIN, json={"mine_ids": [mids[1]]})
    assert r.json()["mine_ids"] == [mids[1]]
    assert client.delete(f"/api/v1/mines/{mids[1]}", headers=ADMIN).status_code == 204
    assert client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()["mine_ids"] == []
    # moving the camera off the DEM is refused and the stored camera is unchanged
    r = client.put(f"/api/v1/cameras/{cid}", headers=ADMIN, json={"latitude": 0.0})
    assert r.status_code == 422
    assert client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()["latitude"] == -9.6365


def test_live_source_url_is_checked_and_never_answered_whole(client: TestClient) -> None:
    """A live URL with a bad port or no host is a 422 naming live_url (the camera list stays
    readable); credentials, queries and password-like path segments are never answered."""
    from tests.test_spatial_api import _camera

    cid = _camera(client, with_mine=False)
    for bad in ("rtsp://cam.example:99999/s", "rtsp://u:p@host:abc/x", "http://[zz/x", "rtsp:///x"):
        r = client.put(f"/api/v1/cameras/{cid}", headers=ADMIN, json={"live_url": bad})
        loc = r.json()["detail"][0]["loc"] if r.status_code == 422 else None
        assert loc and loc[-1] == "live_url", (bad, r.text)
    assert client.get("/api/v1/cameras", headers=ADMIN).status_code == 200
    url = "rtsp://admin:s3cret@[fd00::5]:554/Streaming/Channels/101/password=s3cret?token=s3cret"
    r = client.put(f"/api/v1/cameras/{cid}", headers=ADMIN, json={"live_url": url})
    assert r.status_code == 200, r.text
    assert r.json()["live_source"] == "rtsp://***@[fd00::5]:554/Streaming/Channels/101/***"
    everything = (
        client.get("/api/v1/audit", headers=ADMIN).text
        + client.get("/api/v1/cameras", headers=ADMIN).text
    )
    assert "s3cret" not in everything
