"""Below the licence floor, end to end (issue 19): a real GeoTIFF with a pit dug below a
licence's floor, a camera looking at it, detections that raise `below_floor` after the
usual inertia, and the floor contour in the camera overlay."""

from __future__ import annotations

import io
from datetime import timedelta
from typing import Any

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from pyproj import Transformer
from rasterio.transform import from_origin

from tests.conftest import ADMIN
from tests.ingest_helpers import box, t0
from tests.test_spatial_api import CAL

E0, N0 = 420_000.0, 5_150_000.0  # the pit's centre, UTM 32N
CELL, HALF = 10.0, 3000.0
PIT_DEPTH, PIT_SIGMA = 15.0, 300.0
FLOOR, SIGMA_Z = 390.0, 2.0
TO_LL = Transformer.from_crs(32632, 4326, always_xy=True)


def height(e: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Ground: 400 m at the pit's centre rising 5 % east of it, a Gaussian pit 15 m deep."""
    r2 = (e - E0) ** 2 + (n - N0) ** 2
    return 400.0 + 0.05 * np.maximum(e - E0, 0.0) - PIT_DEPTH * np.exp(-r2 / (2 * PIT_SIGMA**2))


def _geotiff() -> bytes:
    """The DEM as a GeoTIFF (cell centres sampled from `height`)."""
    n = int(2 * HALF / CELL)
    x0, y0 = E0 - HALF, N0 + HALF
    cols, rows = np.meshgrid(np.arange(n), np.arange(n))
    h = height(x0 + (cols + 0.5) * CELL, y0 - (rows + 0.5) * CELL).astype(np.float32)
    buf = io.BytesIO()
    with rasterio.open(
        buf,
        "w",
        driver="GTiff",
        width=n,
        height=n,
        count=1,
        dtype="float32",
        crs="EPSG:32632",
        transform=from_origin(x0, y0, CELL, CELL),
    ) as dst:
        dst.write(h, 1)
    return buf.getvalue()


def _ll(e: float, n: float) -> list[float]:
    lon, lat = TO_LL.transform(e, n)
    return [float(lon), float(lat)]


def _square(half: float) -> list[list[float]]:
    return [
        _ll(E0 + dx, N0 + dy)
        for dx, dy in ((-half, -half), (half, -half), (half, half), (-half, half), (-half, -half))
    ]


@pytest.fixture
def pit(client: TestClient) -> dict:
    """The scene on the test database."""
    return make_pit(client)


def make_pit(client: Any) -> dict:
    """DEM, a licence around the pit with floor 390 m, a camera 1.5 km east looking west
    (`client`: a TestClient or an httpx client of a running server)."""
    r = client.post(
        "/api/v1/dems",
        headers=ADMIN,
        data={"name": "pit", "height_sigma_m": str(SIGMA_Z)},
        files={"file": ("pit.tif", _geotiff(), "image/tiff")},
    )
    assert r.status_code == 201, r.text
    dem = r.json()["id"]
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={
            "name": "Bench <b>pit</b>",
            "licence_no": "FL-1",
            "licensed_area": {"type": "Polygon", "coordinates": [_square(600.0)]},
            "min_elevation_m": FLOOR,
            "max_elevation_m": 520.0,
            "vertical_datum": "1985国家高程基准",
        },
    )
    assert r.status_code == 201, r.text
    mine = r.json()["id"]
    lon, lat = _ll(E0 + 1500.0, N0)
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "East mast",
            "latitude": lat,
            "longitude": lon,
            "mast_height_m": 60,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem,
            "mine_ids": [mine],
        },
    )
    assert r.status_code == 201, r.text
    cam = r.json()["id"]
    r = client.post(f"/api/v1/cameras/{cam}/calibrations", headers=ADMIN, json=CAL)
    assert r.status_code == 201, r.text
    return {"camera": cam, "mine": mine, "ptz": {"pan": 270.0, "tilt": -5.0, "zoom": 1.0}}


def _pixel(client: TestClient, pit: dict, e: float, n: float) -> tuple[float, float]:
    r = client.post(
        f"/api/v1/cameras/{pit['camera']}/project",
        headers=ADMIN,
        json={"ptz": pit["ptz"], "points": [_ll(e, n)]},
    )
    q = r.json()["results"][0]
    assert q["in_frame"] and q["visible"], q
    return q["u"], q["v"]


def test_below_floor_alarm_after_inertia(client: TestClient, pit: dict) -> None:
    bottom = _pixel(client, pit, E0, N0)
    rim = _pixel(client, pit, E0, N0 + 500.0)  # on the plateau, above the floor
    t = t0()
    got = []
    for k in range(4):  # the default rule: 3 detections held 10 s
        body = {
            "camera_id": pit["camera"],
            "captured_at": (t + timedelta(seconds=6 * k)).isoformat(),
            "ptz": pit["ptz"],
            "objects": [
                {"class": "excavator", "bbox": box(bottom), "track_id": "dig"},
                {"class": "excavator", "bbox": box(rim), "track_id": "rim"},
            ],
        }
        r = client.post("/api/v1/detections", headers=ADMIN, json=body)
        assert r.status_code == 201, r.text
        got.append(r.json()["detections"])
    deep, up = got[0]
    # the located height is the DEM's at the pit's bottom (independent: the formula)
    assert deep["height_m"] == pytest.approx(float(height(np.array(E0), np.array(N0))), abs=2.0)
    assert deep["relation"] == "below_floor" and deep["mine_id"] == pit["mine"]
    assert deep["boundary_distance_m"] < -400  # the horizontal distance, inside
    assert f"below the licence floor +{FLOOR:g} m" in deep["reason"]
    assert up["relation"] == "inside"
    assert [g[0]["alarm_id"] is not None for g in got] == [False, False, True, True]
    assert all(g[1]["alarm_id"] is None for g in got)
    alarms = client.get("/api/v1/alarms", headers=ADMIN).json()["items"]
    assert [(a["kind"], a["mine_id"]) for a in alarms] == [("below_floor", pit["mine"])]
    inc = client.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    assert len(inc) == 1 and inc[0]["level"] == "violation"


def test_overlay_has_the_floor_contour(client: TestClient, pit: dict) -> None:
    r = client.get(f"/api/v1/cameras/{pit['camera']}/overlay", headers=ADMIN, params=pit["ptz"])
    assert r.status_code == 200, r.text
    floors = [i for i in r.json()["items"] if i["kind"] == "floor_contour"]
    assert len(floors) == 1
    f = floors[0]
    assert (f["mine_id"], f["elevation_m"], f["part"]) == (pit["mine"], FLOOR, 0)
    pts = np.array([p for line in f["polylines"] for p in line["points"]])
    assert len(pts) > 20
    # where the ground is at the floor, independently: along the east-west line through
    # the pit the height crosses 390 m at two offsets (solved on the formula), projected
    e = np.linspace(E0 - 400, E0 + 400, 80001)
    h = height(e, np.full_like(e, N0))
    cross = e[np.flatnonzero(np.diff(np.sign(h - FLOOR)))]
    assert len(cross) == 2
    for ec in cross:
        u, v = _pixel(client, pit, float(ec), N0)
        d = np.hypot(pts[:, 0] - u, pts[:, 1] - v).min()
        assert d < 6.0, (ec, u, v, d)
