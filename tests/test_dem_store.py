"""DEM storage (issue 19): stored as a tiled, compressed COG with overviews; windows read
from it equal the source's own cells; decimated windows equal block averages; a located
point is the same on a window as on the whole DEM; old stripped blobs still load."""

from __future__ import annotations

import hashlib
import io
from collections.abc import Iterator

import numpy as np
import pytest
import rasterio
from affine import Affine
from fastapi.testclient import TestClient
from pyproj import Transformer
from rasterio.io import MemoryFile
from rasterio.transform import from_origin
from sqlalchemy import create_engine, select, update
from sqlalchemy.orm import Session

from app.db.models import Dem, DemBlob
from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.dem import prepare_dem
from app.geo.georef import locate
from app.services import dem_cache, dem_files
from tests.conftest import ADMIN, DEMS, upload_dem
from tests.geo.helpers import site_for

X0, Y0, CELL = 400_000.0, 5_200_000.0, 10.0
LON, LAT = 7.9522310694662535, 46.76875323913576  # UTM 32N (420000, 5180000)


def _terrain(n: int, seed: int = 3) -> np.ndarray:
    """Hilly float32 heights with a little noise, n x n."""
    y, x = np.mgrid[0:n, 0:n].astype(np.float32)
    h = 1500 + 300 * np.sin(x / 300) * np.cos(y / 410) + 40 * np.sin(x / 37 + y / 53)
    h += np.random.default_rng(seed).normal(0, 0.5, (n, n)).astype(np.float32)
    return h.astype(np.float32)


def _tiff(h: np.ndarray, tiled: bool = False, compress: str | None = None) -> bytes:
    """A UTM 32N GeoTIFF of `h` (stripped and plain unless asked otherwise)."""
    opts: dict[str, object] = {"tiled": True, "blockxsize": 256, "blockysize": 256} if tiled else {}
    if compress:
        opts["compress"] = compress
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=h.shape[1],
            height=h.shape[0],
            count=1,
            dtype="float32",
            crs="EPSG:32632",
            transform=from_origin(X0, Y0, CELL, CELL),
            nodata=-9999.0,
            **opts,
        ) as dst:
            dst.write(h, 1)
        return bytes(mem.read())


def _centre_xy() -> tuple[float, float]:
    """The test point in UTM 32N (pyproj directly)."""
    return Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True).transform(LON, LAT)


def _upload(client: TestClient, payload: bytes, name: str = "big") -> dict:
    """POST a GeoTIFF; the 201 body."""
    r = client.post(
        "/api/v1/dems",
        headers=ADMIN,
        data={"name": name},
        files={"file": ("d.tif", io.BytesIO(payload), "image/tiff")},
    )
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture
def session(db_url: str, client: TestClient) -> Iterator[Session]:
    """A session on the test app's database (the app is up: its schema exists)."""
    engine = create_engine(db_url)
    with Session(engine) as s:
        yield s
    engine.dispose()


@pytest.fixture(scope="module")
def grid_src() -> np.ndarray:
    """A 4096 x 4096 synthetic source grid (10 m cells)."""
    return _terrain(4096)


def test_stored_blob_is_a_tiled_compressed_cog_with_overviews(
    client: TestClient, session: Session, grid_src: np.ndarray
) -> None:
    body = _upload(client, _tiff(grid_src))
    assert body["width"] == body["height"] == 4096
    # statistics gathered strip by strip equal numpy's over the whole source
    assert body["min_height_m"] == float(grid_src.min())
    assert body["max_height_m"] == float(grid_src.max())
    assert body["nodata_fraction"] == 0.0
    blob, record = session.execute(
        select(DemBlob.data, Dem.datum_transformation)
        .join(DemBlob, DemBlob.dem_id == Dem.id)
        .where(Dem.id == body["id"])
    ).one()
    import json

    # the stored bytes' hash, then the datum record's
    h = hashlib.sha256(blob)
    h.update(b"\n" + json.dumps(record, sort_keys=True).encode())
    assert body["sha256"] == h.hexdigest()
    with MemoryFile(blob) as mem, mem.open() as src:
        prof = src.profile
        assert prof["tiled"] and prof["blockxsize"] == prof["blockysize"] == 512
        assert src.compression.name.lower() == "deflate"
        assert src.tags(ns="IMAGE_STRUCTURE").get("PREDICTOR") == "3"
        assert src.overviews(1)[:3] == [2, 4, 8]
        assert src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert np.array_equal(src.read(1), grid_src)  # lossless
    assert len(blob) < grid_src.nbytes  # compressed, overviews included


def test_window_equals_the_source_cells(
    client: TestClient, session: Session, grid_src: np.ndarray
) -> None:
    body = _upload(client, _tiff(grid_src))
    x, y = _centre_xy()
    radius = 3000.0
    win = dem_cache.get_window(session, body["id"], LAT, LON, radius)
    t = win.transform
    assert t.a == CELL and t.e == -CELL
    c0, r0 = (t.c - X0) / CELL, (Y0 - t.f) / CELL
    assert c0 == int(c0) and r0 == int(r0)
    rows, cols = win.shape
    expect = grid_src[int(r0) : int(r0) + rows, int(c0) : int(c0) + cols]
    assert np.array_equal(win.heights, expect)
    # it covers the square and is not much larger
    assert t.c <= x - radius and t.c + cols * CELL >= x + radius
    assert t.f >= y + radius and t.f - rows * CELL <= y - radius
    assert cols * CELL < 2 * radius + 5 * CELL
    # the same window again is the cached object
    assert dem_cache.get_window(session, body["id"], LAT, LON, radius) is win


def test_decimated_window_equals_block_averages(
    client: TestClient, session: Session, grid_src: np.ndarray
) -> None:
    body = _upload(client, _tiff(grid_src))
    radius = 12_000.0  # ~2400 cells a side natively: over 1.5 M cells
    win = dem_cache.get_window(session, body["id"], LAT, LON, radius, max_cells=500_000)
    rows, cols = win.shape
    assert rows * cols <= 500_000
    t = win.transform
    f = round(t.a / CELL)
    assert f == 4 and t.a == 4 * CELL  # the 1:4 overview (1:2 would be ~1.4 M cells)
    c0, r0 = round((t.c - X0) / CELL), round((Y0 - t.f) / CELL)
    assert c0 % f == 0 and r0 % f == 0
    block = grid_src[r0 : r0 + rows * f, c0 : c0 + cols * f].astype(np.float64)
    expect = block.reshape(rows, f, cols, f).mean(axis=(1, 3))
    assert np.abs(win.heights - expect).max() < 0.01


def test_located_point_on_window_equals_whole_dem() -> None:
    """Aletsch: the same rays located on the camera's window and on the whole DEM."""
    prep = prepare_dem((DEMS / "aletsch_aster_25m_epsg21781.tif").read_bytes(), 0)
    whole = prep.grid
    lon, lat, max_range = 8.0937, 46.4285, 4000.0
    from app.geo.dem_store import plan_window, read_window

    x, y = whole.link.from_wgs84(np.array([lon]), np.array([lat]))
    with MemoryFile(prep.blob) as mem, mem.open() as src:
        spec = plan_window(src, float(x[0]), float(y[0]), dem_cache.reach_m(max_range), 10**8)
    h, t = read_window(prep.blob, spec)
    assert h.size < whole.heights.size / 2
    from app.geo.dem import DemGrid

    win = DemGrid(h, t, whole.crs, whole.link)
    hc = float(whole.sample(x, y)[0]) + 30
    cam = CameraModel.at_ptz(
        Intrinsics.linear(1800, 1800, 959.5, 539.5), Mount(), 270.0, -8.0, 1.0, 1920, 1080
    )
    uv = np.column_stack([np.linspace(100, 1800, 40), np.linspace(400, 1070, 40)])
    a = locate(site_for(whole, lon, lat, hc, max_range=max_range), cam, uv)
    b = locate(site_for(win, lon, lat, hc, max_range=max_range), cam, uv)
    assert list(a.status) == list(b.status) and list(a.status).count("located") > 20
    ok = np.array(a.status) == "located"
    de = np.hypot(a.east[ok] - b.east[ok], a.north[ok] - b.north[ok])
    assert de.max() < 0.01  # metres
    assert np.nanmax(np.abs(a.height[ok] - b.height[ok])) < 0.01


def test_large_synthetic_uploads_and_locates(client: TestClient) -> None:
    """6000 x 6000 (36 M cells, 60 km a side): upload, camera, locate."""
    body = _upload(client, _tiff(_terrain(6000, 5), tiled=True, compress="deflate"))
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "tower",
            "latitude": LAT,
            "longitude": LON,
            "mast_height_m": 30,
            "max_range_m": 3000,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": body["id"],
        },
    )
    assert r.status_code == 201, r.text
    base = f"/api/v1/cameras/{r.json()['id']}"
    from tests.test_spatial_api import CAL

    assert client.post(f"{base}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    r = client.post(
        f"{base}/locate",
        headers=ADMIN,
        json={"ptz": {"pan": 90.0, "tilt": -10.0, "zoom": 1.0}, "points": [[960, 900]]},
    )
    assert r.status_code == 200, r.text
    hit = r.json()["results"][0]
    assert hit["status"] == "located" and 0 < hit["distance_m"] < 3000
    png = client.get(f"/api/v1/dems/{body['id']}/hillshade.png", headers=ADMIN)
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"


def test_old_stripped_blob_still_loads(
    client: TestClient, session: Session, grid_src: np.ndarray
) -> None:
    """A blob stored as earlier versions did (here stripped, no overviews) reads whole,
    as a window and decimated."""
    body = _upload(client, _tiff(grid_src[:1024, :1024]))
    old = _tiff(grid_src[:1024, :1024], compress="deflate")
    with MemoryFile(old) as mem, mem.open() as src:
        assert not src.profile.get("tiled") and src.overviews(1) == []
    session.execute(update(DemBlob).where(DemBlob.dem_id == body["id"]).values(data=old))
    fresh = hashlib.sha256(old).hexdigest()  # as rows stored before issue 19: the upload's
    session.execute(update(Dem).where(Dem.id == body["id"]).values(sha256=fresh))
    session.commit()
    whole = dem_cache.get_grid(session, body["id"])
    assert np.array_equal(whole.heights, grid_src[:1024, :1024])
    # a point inside the 1024 x 1024 corner: (X0 + 5 km, Y0 - 5 km)
    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(
        X0 + 5000, Y0 - 5000
    )
    win = dem_cache.get_window(session, body["id"], lat, lon, 1000.0)
    c0, r0 = round((win.transform.c - X0) / CELL), round((Y0 - win.transform.f) / CELL)
    rows, cols = win.shape
    assert np.array_equal(win.heights, grid_src[r0 : r0 + rows, c0 : c0 + cols])
    small = dem_cache.get_window(session, body["id"], lat, lon, 5000.0, max_cells=10_000)
    assert small.heights.size <= 10_000 and small.transform.a > CELL
    t = small.transform
    c0, r0 = round((t.c - X0) / CELL), round((Y0 - t.f) / CELL)
    c1, r1 = round(c0 + small.shape[1] * t.a / CELL), round(r0 - small.shape[0] * t.e / CELL)
    assert abs(float(small.heights.mean()) - float(grid_src[r0:r1, c0:c1].mean())) < 1.0


def test_huge_declared_size_is_refused_naming_file(client: TestClient) -> None:
    """A few KB of sparse tiles declaring 10^6 x 10^6 cells: 422 naming file, nothing stored."""
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=1_000_000,
            height=1_000_000,
            count=1,
            dtype="float32",
            crs="EPSG:32632",
            transform=Affine(1, 0, X0, 0, -1, Y0),
            tiled=True,
            blockxsize=16384,
            blockysize=16384,
            compress="deflate",
            sparse_ok=True,
            BIGTIFF="YES",
        ):
            pass
        payload = bytes(mem.read())
    assert len(payload) < 200_000
    r = client.post(
        "/api/v1/dems",
        headers=ADMIN,
        data={"name": "bomb"},
        files={"file": ("b.tif", io.BytesIO(payload), "image/tiff")},
    )
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "file"]
    assert "over the limit" in r.json()["detail"][0]["msg"]
    assert client.get("/api/v1/dems", headers=ADMIN).json()["items"] == []


def test_rasterio_reads_the_blob_by_window_only(grid_src: np.ndarray) -> None:
    """The stored COG's tiles are independent: a 512 x 512 window decodes one tile."""
    prep = prepare_dem(_tiff(grid_src[:2048, :2048]))
    with MemoryFile(prep.blob) as mem, mem.open() as src:
        assert src.block_shapes == [(512, 512)]
        w = src.read(1, window=rasterio.windows.Window(512, 1024, 512, 512))
    assert np.array_equal(w, grid_src[1024:1536, 512:1024])


def test_blob_file_cache_is_private_and_goes_with_the_dem(
    client: TestClient, session: Session, grid_src: np.ndarray
) -> None:
    """The upload leaves the blob in this machine's 0700 cache directory, byte for byte
    the stored one; a window read after the process cache is emptied and the file removed
    (as another process may) comes from the database, the same; deleting the DEM removes
    the file."""
    import stat

    body = _upload(client, _tiff(grid_src[:1024, :1024]))
    d = dem_files.cache_dir()
    assert d is not None and stat.S_IMODE(d.stat().st_mode) == 0o700
    path = d / f"{body['id']}-{body['sha256']}.tif"
    blob = session.scalar(select(DemBlob.data).where(DemBlob.dem_id == body["id"]))
    assert path.read_bytes() == blob
    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(
        X0 + 5000, Y0 - 5000
    )
    a = dem_cache.get_window(session, body["id"], lat, lon, 800.0).heights.copy()
    with dem_cache._lock:
        dem_cache._entries.clear()
        dem_cache._held[0] = 0
    # the blob is remembered by path; its file removed under it
    dem_cache.get_window(session, body["id"], lat, lon, 10.0)
    path.unlink()
    b = dem_cache.get_window(session, body["id"], lat, lon, 800.0).heights
    assert np.array_equal(a, b)
    assert path.exists()  # spilled again from the database
    assert client.delete(f"/api/v1/dems/{body['id']}", headers=ADMIN).status_code == 204
    dem_cache.forget(body["id"])  # as the server process did (here the same process)
    assert not path.exists() and not path.with_suffix(".json").exists()


def test_a_camera_where_the_dem_crs_cannot_reach_is_a_422(client: TestClient) -> None:
    """A camera at 0°, 0° on the Swiss LV03 DEM: the point has no finite LV03 coordinates
    (the fuzzer found a 500 here); the answer names the position instead."""
    dem = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    body = {"name": "far", "latitude": 0.0, "longitude": 0.0, "height_m": 0.0}
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={**body, "image_width": 16, "image_height": 16, "dem_id": dem["id"]},
    )
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][-1] == "latitude", r.text
