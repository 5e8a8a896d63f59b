"""Licences that cross ±180° longitude: cut there on input, right on both sides of the line.

Real places: a block over Taveuni and the tip of Vanua Levu (Fiji, 16.8° S) and one on the
Chukotka coast (66° N), each from about 179.6° E to 179.6° W, given in WGS84 and in a
projected CRS that spans the line (PDC Mercator EPSG:3832, UTM 60N / 1N). A camera on a
flat DEM in EPSG:3832 looks east across the line at excavators just west and just east
of it.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from pyproj import Geod, Transformer
from rasterio.transform import from_origin
from shapely.geometry import shape

from app.geo.pnpoly import Rings, contains
from tests.conftest import ADMIN

FIJI = [(179.6, -16.95), (-179.6, -16.95), (-179.6, -16.55), (179.6, -16.55), (179.6, -16.95)]
CHUKOTKA = [(179.5, 65.9), (-179.5, 65.9), (-179.5, 66.3), (179.5, 66.3), (179.5, 65.9)]
SHAPES = {
    "fiji-wgs84": (FIJI, 4326),
    "fiji-pdc-mercator": (FIJI, 3832),
    "chukotka-wgs84": (CHUKOTKA, 4326),
    "chukotka-utm60n": (CHUKOTKA, 32660),
    "chukotka-utm1n": (CHUKOTKA, 32601),
}


def _in(corners: list[tuple[float, float]], epsg: int) -> list[list[float]]:
    """The WGS84 corners in `epsg`."""
    if epsg == 4326:
        return [list(p) for p in corners]
    tr = Transformer.from_crs(4326, epsg, always_xy=True)
    return [list(tr.transform(*p)) for p in corners]


def _true_area_m2(corners: list[tuple[float, float]]) -> float:
    """The block's area on the ellipsoid, from its corners taken the short way round."""
    lon = np.unwrap(np.radians([p[0] for p in corners]))
    area, _ = Geod(ellps="WGS84").polygon_area_perimeter(np.degrees(lon), [p[1] for p in corners])
    return abs(area)


def _post_mine(client: TestClient, corners: list, epsg: int, **kw: object) -> dict:
    """Create the licence; its body."""
    body = {
        "name": "Across the line",
        "licence_no": f"AM-{epsg}",
        "crs": f"EPSG:{epsg}",
        "licensed_area": {"type": "Polygon", "coordinates": [_in(corners, epsg)]},
        **kw,
    }
    r = client.post("/api/v1/mines", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()


@pytest.mark.parametrize("name", list(SHAPES))
def test_licence_across_the_line_is_cut_there(client: TestClient, name: str) -> None:
    corners, epsg = SHAPES[name]
    mine = _post_mine(client, corners, epsg)
    got = client.get(f"/api/v1/mines/{mine['id']}", headers=ADMIN).json()
    area = got["licensed_area"]
    assert area["type"] == "MultiPolygon"
    parts = [shape({"type": "Polygon", "coordinates": p}) for p in area["coordinates"]]
    assert len(parts) == 2
    east, west = sorted(parts, key=lambda p: -p.bounds[0])
    assert east.bounds[0] == pytest.approx(corners[0][0], abs=1e-6) and east.bounds[2] == 180.0
    assert west.bounds[0] == -180.0 and west.bounds[2] == pytest.approx(corners[1][0], abs=1e-6)
    lat_s, lat_n = corners[0][1], corners[2][1]
    for p in parts:
        assert p.bounds[1] == pytest.approx(lat_s, abs=1e-6)
        assert p.bounds[3] == pytest.approx(lat_n, abs=1e-6)
    # the area is the block's (not the rest of the latitude band round the globe)
    assert got["area_m2"] == pytest.approx(_true_area_m2(corners), rel=1e-3)

    rings = Rings.of([np.asarray(r) for p in area["coordinates"] for r in p])
    lat = (lat_s + lat_n) / 2
    lon = np.array([179.99, 179.9999, -179.9999, -179.99, 179.7, -179.7, 0.0, 90.0, -90.0])
    inside = contains(rings, lon, np.full(lon.size, lat))
    assert inside.tolist() == [True] * 6 + [False] * 3


def test_already_cut_multipolygon_and_lon_past_180_are_kept_or_normalised(
    client: TestClient,
) -> None:
    """RFC 7946 input (already cut) stays as it is; a ring given as 179.6..180.4 (past
    180°) is stored in [-180, 180], cut at the line."""
    east = [[179.6, -16.95], [180.0, -16.95], [180.0, -16.55], [179.6, -16.55], [179.6, -16.95]]
    west = [[-180.0, -16.95], [-179.6, -16.95], [-179.6, -16.55], [-180.0, -16.55]]
    west.append(west[0])
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={
            "name": "cut",
            "licence_no": "RFC",
            "licensed_area": {"type": "MultiPolygon", "coordinates": [[east], [west]]},
        },
    )
    assert r.status_code == 201, r.text
    assert r.json()["licensed_area"]["coordinates"] == [[east], [west]]
    past = [[179.6, -16.95], [180.4, -16.95], [180.4, -16.55], [179.6, -16.55], [179.6, -16.95]]
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={
            "name": "past",
            "licence_no": "PAST",
            "licensed_area": {"type": "Polygon", "coordinates": [past]},
        },
    )
    assert r.status_code == 201, r.text
    area = r.json()["licensed_area"]
    assert area["type"] == "MultiPolygon"
    xs = [x for p in area["coordinates"] for ring in p for x, _ in ring]
    assert min(xs) == -180.0 and max(xs) == 180.0
    assert r.json()["area_m2"] == pytest.approx(_true_area_m2(FIJI), rel=1e-3)


def test_hole_near_the_line_and_ring_round_a_pole(client: TestClient) -> None:
    """A hole just west of the line inside a crossing shell is kept; a ring that goes
    round the pole is a 422 naming the ring."""
    hole = [[-179.9, -16.8], [-179.8, -16.8], [-179.8, -16.7], [-179.9, -16.7], [-179.9, -16.8]]
    r = client.post(
        "/api/v1/restricted-zones",
        headers=ADMIN,
        json={"name": "reef", "area": {"type": "Polygon", "coordinates": [FIJI, hole]}},
    )
    assert r.status_code == 201, r.text
    area = r.json()["area"]
    assert area["type"] == "MultiPolygon"
    rings = Rings.of([np.asarray(ring) for p in area["coordinates"] for ring in p])
    inside = contains(rings, np.array([-179.85, -179.95, 179.95]), np.full(3, -16.75))
    assert inside.tolist() == [False, True, True]
    cap = [[lon, 80.0] for lon in (-180.0, -90.0, 0.0, 90.0, 180.0)]
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={
            "name": "cap",
            "licence_no": "POLE",
            "licensed_area": {"type": "Polygon", "coordinates": [[*cap[:-1], [-180.0, 80.0]]]},
        },
    )
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "licensed_area", "coordinates", 0] and "pole" in d["msg"]


# --- a camera on Taveuni looking east across the line -----------------------------------
CAMERA = (179.97, -16.75)  # lon, lat; 100 m DEM + 500 m above it
SPOTS = {"west": (179.995, -16.75), "east": (-179.995, -16.75)}
PTZ = {"pan": 90.0, "tilt": -9.0, "zoom": 1.0}
CAL = {
    "intrinsics": {"model": "linear_zoom", "fx1": 1800, "fy1": 1800, "cx": 959.5, "cy": 539.5},
    "mount": {"tilt_offset_deg": 0.0},
}


def _flat_dem(path: Path) -> Path:
    """A flat 100 m GeoTIFF in PDC Mercator (EPSG:3832) over both sides of the line."""
    tr = Transformer.from_crs(4326, 3832, always_xy=True)
    x0, y0 = tr.transform(179.85, -16.65)
    x1, y1 = tr.transform(-179.85, -16.85)
    cell = 100.0
    w, h = int((x1 - x0) / cell), int((y0 - y1) / cell)
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=w,
        height=h,
        count=1,
        dtype="float32",
        crs="EPSG:3832",
        transform=from_origin(x0, y0, cell, cell),
    ) as ds:
        ds.write(np.full((1, h, w), 100.0, np.float32))
    return path


def test_detections_either_side_of_the_line_are_inside(client: TestClient, tmp_path: Path) -> None:
    with _flat_dem(tmp_path / "taveuni.tif").open("rb") as f:
        r = client.post(
            "/api/v1/dems", headers=ADMIN, data={"name": "taveuni"}, files={"file": ("t.tif", f)}
        )
    assert r.status_code == 201, r.text
    dem_id = r.json()["id"]
    mine = _post_mine(client, FIJI, 3832, warning_band_m=20)
    cam = {
        "name": "Taveuni",
        "longitude": CAMERA[0],
        "latitude": CAMERA[1],
        "height_m": 600,
        "image_width": 1920,
        "image_height": 1080,
        "dem_id": dem_id,
        "mine_ids": [mine["id"]],
    }
    r = client.post("/api/v1/cameras", headers=ADMIN, json=cam)
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    assert client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=CAL).is_success
    res = client.post(
        f"/api/v1/cameras/{cid}/project",
        headers=ADMIN,
        json={"ptz": PTZ, "points": [list(p) for p in SPOTS.values()]},
    ).json()["results"]
    assert all(q["in_frame"] and q["visible"] for q in res), res
    objects = [
        {"class": "excavator", "bbox": [q["u"] - 12, q["v"] - 18, q["u"] + 12, q["v"]]} for q in res
    ]
    t = datetime.now(UTC) - timedelta(minutes=5)
    r = client.post(
        "/api/v1/detections",
        headers=ADMIN,
        json={"camera_id": cid, "captured_at": t.isoformat(), "ptz": PTZ, "objects": objects},
    )
    assert r.status_code == 201, r.text
    dets = r.json()["detections"]
    for (side, (lon, lat)), d in zip(SPOTS.items(), dets, strict=True):
        assert d["relation"] == "inside", (side, d)
        assert d["mine_id"] == mine["id"]
        assert abs(d["longitude"] - lon) < 0.002 and abs(d["latitude"] - lat) < 0.002
        # deep inside: the cut at 180° is not a boundary (the nearest edge is ~20 km off)
        assert d["distance_to_boundary_m"] < -15_000, (side, d)
    # the camera's overlay draws the licence's outline, never the cut along 180°
    ov = client.get(f"/api/v1/cameras/{cid}/overlay", headers=ADMIN, params=PTZ).json()
    lic = [i for i in ov["items"] if i["kind"] == "licensed_area"]
    assert lic and lic[0]["polylines"] == []  # the block's edges are all out of frame
