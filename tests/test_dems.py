"""DEM upload through the API on the five real DEMs, hillshade, and rejections."""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from pyproj import CRS, Transformer
from rasterio.io import MemoryFile
from rasterio.transform import from_origin

from app.main import create_app
from tests.conftest import ADMIN, DEMS, make_settings, upload_dem


def _source_stats(name: str, nodata: float | None = None) -> tuple[float, float, list[float]]:
    """Min and max valid height and the WGS84 bounds, read straight from the file."""
    with rasterio.open(DEMS / name) as src:
        band = src.read(1).astype(float)
        nd = nodata if nodata is not None else src.nodata
        valid = np.isfinite(band) & (band != nd if nd is not None else True)
        b = src.bounds
        tr = Transformer.from_crs(src.crs.to_wkt(), "EPSG:4326", always_xy=True)
        w, s, e, n = tr.transform_bounds(b.left, b.bottom, b.right, b.top)
    return float(band[valid].min()), float(band[valid].max()), [w, s, e, n]


@pytest.mark.parametrize(
    ("name", "nodata", "epsg", "res_range", "resampled"),
    [
        ("aletsch_aster_25m_epsg21781.tif", 0, 21781, (24.99, 25.01), False),
        ("zion_srtm_90m_epsg4326.tif", None, 32612, (70.0, 95.0), True),
        ("small_30m_utm17s.tif", None, 32717, (30.84, 30.86), False),
        ("flat_epsg4326.tif", None, 32614, (70.0, 95.0), True),
        ("nz_elev_1000m_nztm.tif", None, None, (999.9, 1000.1), False),
    ],
)
def test_real_dems_load_with_metric_grid(
    client: TestClient,
    name: str,
    nodata: float | None,
    epsg: int | None,
    res_range: tuple[float, float],
    resampled: bool,
) -> None:
    body = upload_dem(client, name, nodata)
    assert body["epsg"] == epsg
    assert body["resampled"] is resampled
    assert CRS.from_wkt(body["crs_wkt"]).is_projected
    for r in body["resolution_m"]:
        assert res_range[0] <= r <= res_range[1]
    lo, hi, bounds = _source_stats(name, nodata)
    if resampled:  # bilinear resampling stays inside the source range
        assert lo - 1e-3 <= body["min_height_m"] <= lo + 30
        assert hi - 30 <= body["max_height_m"] <= hi + 1e-3
    else:
        assert body["min_height_m"] == pytest.approx(lo)
        assert body["max_height_m"] == pytest.approx(hi)
    # the metric grid covers the source extent (resampling may pad it by about a cell)
    got = body["bounds_wgs84"]
    tol = 0.02
    assert got[0] <= bounds[0] + tol and got[1] <= bounds[1] + tol
    assert got[2] >= bounds[2] - tol and got[3] >= bounds[3] - tol
    assert got[0] >= bounds[0] - 0.2 and got[3] <= bounds[3] + 0.2
    again = client.get(f"/api/v1/dems/{body['id']}", headers=ADMIN).json()
    assert again == body


def test_wkt_only_crs_is_kept(client: TestClient) -> None:
    body = upload_dem(client, "nz_elev_1000m_nztm.tif")
    crs = CRS.from_wkt(body["crs_wkt"])
    crs = crs.source_crs if crs.is_bound else crs  # the WKT carries TOWGS84
    assert body["epsg"] is None
    assert crs.coordinate_operation.method_name == "Transverse Mercator"
    # NZTM: central meridian 173 E; Aoraki/Mount Cook (about 3724 m) is the summit region
    assert 165 < body["bounds_wgs84"][0] < 167 and 178 < body["bounds_wgs84"][2] < 180
    assert body["nodata_fraction"] > 0.5  # the sea around the islands is no-data
    assert 3600 < body["max_height_m"] < 4200


def test_nodata_override_removes_aletsch_zero_fill(client: TestClient) -> None:
    raw = upload_dem(client, "aletsch_aster_25m_epsg21781.tif")
    fixed = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    assert raw["min_height_m"] == 0 and raw["nodata_fraction"] == 0
    assert fixed["min_height_m"] > 800
    assert fixed["nodata_fraction"] > 0.005


def test_hillshade_png_lines_up_with_dem(client: TestClient) -> None:
    body = upload_dem(client, "zion_srtm_90m_epsg4326.tif")
    r = client.get(f"/api/v1/dems/{body['id']}/hillshade.png", headers=ADMIN)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.ndim == 3 and img.shape[2] == 4
    alpha = img[..., 3]
    assert (alpha == 255).mean() > 0.8  # mostly terrain
    assert (alpha == 0).any()  # warped corners are transparent, not black ground
    grey = img[..., :3][alpha == 255].mean(axis=1)
    assert grey.std() > 10  # relief is visible, not a flat fill
    w, s, e, n = json.loads(r.headers["x-bounds-wgs84"])
    dw, ds, de, dn = body["bounds_wgs84"]
    assert abs(w - dw) < 0.01 and abs(e - de) < 0.01 and abs(s - ds) < 0.01 and abs(n - dn) < 0.01


def _tiff(count: int = 1, crs: object = "EPSG:32650", dtype: str = "float32") -> bytes:
    """A small in-memory GeoTIFF."""
    arr = np.random.default_rng(1).uniform(100, 200, (count, 20, 20)).astype(dtype)
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=20,
            height=20,
            count=count,
            dtype=dtype,
            crs=crs,
            transform=from_origin(500000, 3000000, 30, 30),
        ) as dst:
            dst.write(arr)
        return bytes(mem.read())


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (b"this is not a raster at all", "not a raster"),
        (_tiff(count=3, dtype="uint8"), "3 bands"),
        (_tiff(crs=None), "no CRS"),
        (_tiff(crs='LOCAL_CS["site grid",UNIT["metre",1]]'), "not geographic or projected"),
        (b"", "empty"),
    ],
)
def test_bad_rasters_are_422(client: TestClient, payload: bytes, needle: str) -> None:
    r = client.post(
        "/api/v1/dems",
        headers=ADMIN,
        data={"name": "bad"},
        files={"file": ("x.tif", io.BytesIO(payload), "image/tiff")},
    )
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert needle in detail[0]["msg"]
    assert detail[0]["loc"] == ["body", "file"]
    assert client.get("/api/v1/dems", headers=ADMIN).json()["items"] == []


def test_dem_upload_over_limit_is_413(db_url: str, tmp_path: Path) -> None:
    app = create_app(make_settings(db_url, tmp_path, max_dem_upload_bytes=100_000))
    with TestClient(app) as c, open(DEMS / "aletsch_aster_25m_epsg21781.tif", "rb") as f:
        r = c.post(
            "/api/v1/dems",
            headers=ADMIN,
            data={"name": "big"},
            files={"file": ("a.tif", f, "image/tiff")},
        )
        assert r.status_code == 413
        assert "limit" in r.json()["detail"]
        assert c.get("/api/v1/dems", headers=ADMIN).json()["items"] == []


def test_dem_in_use_cannot_be_deleted(client: TestClient) -> None:
    dem = upload_dem(client, "small_30m_utm17s.tif")
    cam = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "c",
            "latitude": -9.636,
            "longitude": -78.30,
            "mast_height_m": 20,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem["id"],
        },
    )
    assert cam.status_code == 201, cam.text
    assert client.delete(f"/api/v1/dems/{dem['id']}", headers=ADMIN).status_code == 409
    assert client.delete(f"/api/v1/cameras/{cam.json()['id']}", headers=ADMIN).status_code == 204
    assert client.delete(f"/api/v1/dems/{dem['id']}", headers=ADMIN).status_code == 204
    assert client.get(f"/api/v1/dems/{dem['id']}", headers=ADMIN).status_code == 404
