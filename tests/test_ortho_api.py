"""The frame on the map over HTTP: the ortho PNG, its bounds, caching, errors and scopes."""

from __future__ import annotations

from datetime import datetime, timedelta

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Transformer

from app.services import ortho as ortho_service
from tests.conftest import ADMIN
from tests.ingest_helpers import make_site, post_frame, t0
from tests.test_spatial_api import PTZ

TO_WGS84 = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)
TO_MERC = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)


@pytest.fixture(autouse=True)
def _cold_caches() -> None:
    """Each test starts with empty ortho caches (they are per process)."""
    ortho_service.MAPS.clear()
    ortho_service.PNGS.clear()


def _png(r) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The answer decoded with its alpha."""
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.ndim == 3 and img.shape[2] == 4
    return img


def _bounds(r) -> tuple[float, float, float, float]:  # type: ignore[no-untyped-def]
    """south, west, north, east from the header."""
    s, w, n, e = (float(v) for v in r.headers["x-ortho-bounds"].split(","))
    assert s < n and w < e
    return s, w, n, e


def test_ortho_png_matches_the_frame_and_is_cached(client: TestClient) -> None:
    site = make_site(client)
    cid = site.camera_id
    fid = post_frame(client, site, t0())
    url = f"/api/v1/cameras/{cid}/frames/{fid}/ortho.png?zoom=12"
    r = client.get(url, headers=ADMIN)
    img = _png(r)
    s, w, n, e = _bounds(r)
    assert r.headers["x-ortho-cache"] == "miss" and r.headers["x-ortho-frame-id"] == fid
    assert r.headers["cache-control"].startswith("private")
    alpha = img[..., 3]
    assert set(np.unique(alpha)) == {0, 255} and 0.02 < (alpha == 255).mean() < 0.9

    # the footprint (an independent border cast) lies inside the bounds, tightly
    fp = client.get(f"/api/v1/cameras/{cid}/footprint", headers=ADMIN, params=PTZ).json()
    ring = np.asarray(fp["geometry"]["coordinates"][0])
    assert (ring[:, 0] >= w).all() and (ring[:, 0] <= e).all()
    assert (ring[:, 1] >= s).all() and (ring[:, 1] <= n).all()
    x0, y0 = TO_MERC.transform(w, s)
    x1, y1 = TO_MERC.transform(e, n)
    px = (x1 - x0) / img.shape[1]
    assert abs(px - (y1 - y0) / img.shape[0]) < 1e-6 * px  # square pixels
    fx, fy = TO_MERC.transform(ring[:, 0], ring[:, 1])
    assert min(fx) - x0 < 2 * px and x1 - max(fx) < 2 * px  # no more than the footprint
    assert min(fy) - y0 < 2 * px and y1 - max(fy) < 2 * px

    # sampled map pixels against /project (pyproj for the pixel centres) and the JPEG
    jpeg = client.get(f"/api/v1/frames/{fid}.jpg", headers=ADMIN).content
    frame = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).astype(np.float32)
    rng = np.random.default_rng(1)
    rows, cols = rng.integers(0, img.shape[0], 3000), rng.integers(0, img.shape[1], 3000)
    lon, lat = TO_WGS84.transform(x0 + (cols + 0.5) * px, y1 - (rows + 0.5) * px)
    pts = [[a, b] for a, b in zip(lon, lat, strict=True)]
    res = client.post(
        f"/api/v1/cameras/{cid}/project", headers=ADMIN, json={"ptz": PTZ, "points": pts}
    ).json()["results"]
    seen = np.array([q["in_frame"] and q["visible"] for q in res])
    shown = alpha[rows, cols] == 255
    assert shown.sum() > 100
    # what /project sees is shown; a few more shown: its occlusion tolerance is half ours
    # (0.75 DEM cell or 0.2 % of the distance, against 1.5 cells or 0.3 % of the range)
    assert shown[seen].mean() > 0.99 and seen[shown].mean() > 0.95, (seen != shown).sum()
    uv = np.array([[q["u"], q["v"]] for q, ok in zip(res, shown & seen, strict=True) if ok])
    want = cv2.remap(frame, *np.float32(uv.T).reshape(2, -1, 1), cv2.INTER_LINEAR)[:, 0]
    got = img[rows[shown & seen], cols[shown & seen], :3].astype(np.float32)
    assert np.median(np.abs(got - want)) <= 1.0 and np.percentile(np.abs(got - want), 99) <= 4

    # the PNG again: the same bytes from the cache; a validator answers 304
    again = client.get(url, headers=ADMIN)
    assert again.content == r.content and again.headers["x-ortho-cache"] == "png"
    etag = r.headers["etag"]
    assert client.get(url, headers={**ADMIN, "If-None-Match": etag}).status_code == 304
    # the newest frame: the same picture, never cached by the browser
    latest = client.get(f"/api/v1/cameras/{cid}/frames/latest/ortho.png?zoom=12", headers=ADMIN)
    assert latest.content == r.content and latest.headers["cache-control"] == "no-store"
    meta = client.get(f"/api/v1/cameras/{cid}/frames/latest/ortho?zoom=12", headers=ADMIN).json()
    assert meta["frame_id"] == fid and (meta["height"], meta["width"]) == img.shape[:2]
    assert [meta["bounds"][k] for k in ("south", "west", "north", "east")] == [s, w, n, e]
    assert client.get(meta["png_url"], headers=ADMIN).content == r.content
    # a second frame at the same PTZ: a new PNG through the cached sampling map
    fid2 = post_frame(client, site, t0() + timedelta(seconds=5))
    r2 = client.get(f"/api/v1/cameras/{cid}/frames/{fid2}/ortho.png?zoom=12", headers=ADMIN)
    assert r2.headers["x-ortho-cache"] == "map" and _png(r2).shape == img.shape
    assert r2.headers["x-ortho-frame-id"] == fid2 and r2.headers["etag"] != etag
    # a newer frame taken while the head slewed: "latest" stays on the newest still one
    moving = _post(client, cid, t0() + timedelta(seconds=9), moving=True)
    newest = client.get(f"/api/v1/cameras/{cid}/frames/latest", headers=ADMIN).json()
    assert newest["frame_id"] == moving and newest["moving"] is True
    latest = client.get(f"/api/v1/cameras/{cid}/frames/latest/ortho.png?zoom=12", headers=ADMIN)
    assert latest.headers["x-ortho-frame-id"] == fid2 and latest.content == r2.content
    meta = client.get(f"/api/v1/cameras/{cid}/frames/latest/ortho", headers=ADMIN).json()
    assert meta["frame_id"] == fid2
    # by size: that many pixels on the longer side, the same ground
    small = client.get(f"/api/v1/cameras/{cid}/frames/{fid}/ortho.png?size=256", headers=ADMIN)
    assert max(_png(small).shape[:2]) == 256


def test_ortho_refusals_and_scopes(client: TestClient) -> None:
    site = make_site(client)
    cid = site.camera_id
    fid = post_frame(client, site, t0())
    base = f"/api/v1/cameras/{cid}/frames"
    cam = client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()
    body = {k: cam[k] for k in ("latitude", "longitude", "image_width", "image_height", "dem_id")}
    body = {**body, "name": "uncalibrated", "mast_height_m": 30}
    r = client.post("/api/v1/cameras", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    other = r.json()["id"]
    # another camera's frame, an unknown frame, a camera without frames, an unknown camera
    for path in (
        f"/api/v1/cameras/{other}/frames/{fid}/ortho.png",
        f"{base}/{'0' * 32}/ortho.png",
        f"/api/v1/cameras/{other}/frames/latest/ortho",
        "/api/v1/cameras/999/frames/latest/ortho.png",
    ):
        assert client.get(path, headers=ADMIN).status_code == 404, path
    # only a moving frame: no still frame to drape yet
    _post(client, other, t0() + timedelta(seconds=1), moving=True)
    r = client.get(f"/api/v1/cameras/{other}/frames/latest/ortho.png", headers=ADMIN)
    assert r.status_code == 404 and "still frame" in r.json()["detail"]
    # a still frame of a camera without a calibration
    _post(client, other, t0())
    r = client.get(f"/api/v1/cameras/{other}/frames/latest/ortho.png", headers=ADMIN)
    assert r.status_code == 409 and "calibration" in r.json()["detail"]
    # bad zoom and size name their field
    for query, field in (
        ("zoom=-1", "zoom"),
        ("zoom=25", "zoom"),
        ("zoom=nan", "zoom"),
        ("zoom=abc", "zoom"),
        ("zoom=12.5", "zoom"),  # whole zoom levels only
        ("size=1000", "size"),  # 256, 512, 1024 or 2048 only
        ("size=300", "size"),
        ("size=8", "size"),
        ("size=4096", "size"),
        ("size=1.5", "size"),
        ("zoom=14&size=512", "size"),
    ):
        for path in (f"{base}/{fid}/ortho.png", f"{base}/latest/ortho"):
            r = client.get(f"{path}?{query}", headers=ADMIN)
            assert r.status_code == 422, (query, r.text)
            assert r.json()["detail"][0]["loc"] == ["query", field], (query, r.json())
    # a bad frame id is refused by its shape
    assert client.get(f"{base}/XYZ/ortho.png", headers=ADMIN).status_code == 422
    # read scope; no key, a wrong key, an ingest-only key are refused
    keys = {}
    for scopes in (["read"], ["ingest"]):
        k = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
        keys[scopes[0]] = {"Authorization": f"Bearer {k.json()['key']}"}
    url = f"{base}/{fid}/ortho.png?size=256"
    assert client.get(url).status_code == 401
    assert client.get(url, headers={"Authorization": "Bearer nope"}).status_code == 401
    assert client.get(url, headers=keys["ingest"]).status_code == 403
    assert max(_png(client.get(url, headers=keys["read"])).shape[:2]) == 256
    assert client.get(f"{base}/{fid}/ortho?size=256", headers=keys["ingest"]).status_code == 403


def test_cold_map_builds_wait_for_a_free_slot(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the process's build slots all taken, a request that needs a new sampling map
    answers 503 with Retry-After; cached maps and PNGs are still served; once a slot is
    free the same request is built."""
    site = make_site(client)
    cid = site.camera_id
    fid = post_frame(client, site, t0())
    base = f"/api/v1/cameras/{cid}/frames"
    monkeypatch.setattr(ortho_service, "BUILD_WAIT_S", 0.05)
    cached = client.get(f"{base}/{fid}/ortho.png?size=256", headers=ADMIN)
    assert cached.headers["x-ortho-cache"] == "miss"
    slots = ortho_service.BUILD_SLOTS  # the real semaphore: two builds hold it
    assert slots.acquire(timeout=10) and slots.acquire(timeout=10)
    try:
        for _ in range(2):  # nothing half-built is kept by a refusal
            r = client.get(f"{base}/{fid}/ortho.png?size=512", headers=ADMIN)
            assert r.status_code == 503, r.text
            assert r.headers["retry-after"] == str(ortho_service.BUILD_RETRY_S)
            assert "busy" in r.json()["detail"]
        again = client.get(f"{base}/{fid}/ortho.png?size=256", headers=ADMIN)
        assert again.headers["x-ortho-cache"] == "png" and again.content == cached.content
        fid2 = post_frame(client, site, t0() + timedelta(seconds=5))  # the same PTZ
        r = client.get(f"{base}/{fid2}/ortho.png?size=256", headers=ADMIN)
        assert r.status_code == 200 and r.headers["x-ortho-cache"] == "map"
    finally:
        slots.release()
        slots.release()
    r = client.get(f"{base}/{fid}/ortho.png?size=512", headers=ADMIN)
    assert r.status_code == 200 and r.headers["x-ortho-cache"] == "miss"
    assert max(_png(r).shape[:2]) == 512


def _post(client: TestClient, camera_id: int, t: datetime, moving: bool = False) -> str:
    """Upload a plain 1920x1080 frame at PTZ (taken while slewing or not); its id."""
    jpeg = cv2.imencode(".jpg", np.full((1080, 1920, 3), 90, np.uint8))[1].tobytes()
    fields = {k: str(v) for k, v in PTZ.items()}
    r = client.post(
        f"/api/v1/cameras/{camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": t.isoformat(), "moving": str(moving).lower(), **fields},
        files={"file": ("f.jpg", jpeg, "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    return str(r.json()["frame_id"])
