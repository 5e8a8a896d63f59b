"""Calibration versions and the locate / project / footprint / overlay endpoints."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.conftest import ADMIN, upload_dem

CAL = {
    "intrinsics": {
        "model": "linear_zoom",
        "fx1": 1800.0,
        "fy1": 1800.0,
        "cx": 959.5,
        "cy": 539.5,
        "dist": [0, 0, 0, 0, 0],
    },
    "mount": {
        "azimuth_offset_deg": 0.0,
        "pan_sign": 1,
        "tilt_offset_deg": 0.0,
        "tilt_sign": 1,
        "roll_deg": 0.0,
        "mount_tilt_deg": 0.0,
        "mount_tilt_azimuth_deg": 0.0,
    },
    "refraction_k": 0.13,
}
PTZ = {"pan": 270.0, "tilt": -8.0, "zoom": 1.0}


def _camera(client: TestClient, with_mine: bool = True) -> int:
    """A camera on a high point of the Aletsch DEM looking at ground 2-3 km west."""
    dem = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    mine_ids = []
    if with_mine:
        sq = [[8.055, 46.425], [8.065, 46.425], [8.065, 46.435], [8.055, 46.435], [8.055, 46.425]]
        r = client.post(
            "/api/v1/mines",
            headers=ADMIN,
            json={
                "name": "<img src=x onerror=alert(1)>",
                "licence_no": "AL-1",
                "licensed_area": {"type": "Polygon", "coordinates": [sq]},
            },
        )
        mine_ids.append(r.json()["id"])
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "Eggishorn",
            "latitude": 46.4285,
            "longitude": 8.0937,
            "mast_height_m": 30,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem["id"],
            "mine_ids": mine_ids,
        },
    )
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_calibration_versions(client: TestClient) -> None:
    cid = _camera(client, with_mine=False)
    base = f"/api/v1/cameras/{cid}"
    assert (
        client.post(
            f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700]]}
        ).status_code
        == 409
    )
    r1 = client.post(f"{base}/calibrations", headers=ADMIN, json=CAL)
    assert r1.status_code == 201 and r1.json()["version"] == 1 and r1.json()["is_active"]
    cal2 = {**CAL, "mount": {**CAL["mount"], "azimuth_offset_deg": 5.0}}
    r2 = client.post(f"{base}/calibrations", headers=ADMIN, json=cal2)
    assert r2.json()["version"] == 2
    items = client.get(f"{base}/calibrations", headers=ADMIN).json()["items"]
    assert [(c["version"], c["is_active"]) for c in items] == [(2, True), (1, False)]
    loc2 = client.post(
        f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700]]}
    ).json()["results"][0]
    assert client.post(f"{base}/calibrations/1/activate", headers=ADMIN).status_code == 200
    loc1 = client.post(
        f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700]]}
    ).json()["results"][0]
    assert loc1["longitude"] != loc2["longitude"]  # the active version is the one used
    assert client.post(f"{base}/calibrations/9/activate", headers=ADMIN).status_code == 404
    bad = {
        **CAL,
        "intrinsics": {
            "model": "zoom_table",
            "stops": [
                {"zoom": 2, "fx": 100, "fy": 100, "cx": 1, "cy": 1},
                {"zoom": 1, "fx": 100, "fy": 100, "cx": 1, "cy": 1},
            ],
        },
    }
    assert client.post(f"{base}/calibrations", headers=ADMIN, json=bad).status_code == 422


def test_locate_project_footprint_overlay(client: TestClient) -> None:
    cid = _camera(client)
    base = f"/api/v1/cameras/{cid}"
    client.post(f"{base}/calibrations", headers=ADMIN, json=CAL)
    r = client.post(
        f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700], [960, 10]]}
    )
    assert r.status_code == 200, r.text
    hit, sky = r.json()["results"]
    assert hit["status"] == "located" and 2000 < hit["distance_m"] < 4000
    assert hit["range_m"] > hit["distance_m"] and hit["grazing"] is False
    # slant range, horizontal distance, and the old name as its deprecated alias
    assert hit["ground_distance_m"] == hit["distance_m"] < hit["range_m"]
    assert sky["ground_distance_m"] is None and sky["range_m"] is None
    assert hit["uncertainty"]["semi_major_m"] > hit["uncertainty"]["semi_minor_m"] > 0
    assert 8.0 < hit["longitude"] < 8.0937 and sky["status"] == "sky" and sky["latitude"] is None
    back = client.post(
        f"{base}/project",
        headers=ADMIN,
        json={
            "ptz": PTZ,
            "points": [
                [hit["longitude"], hit["latitude"]],
                [hit["longitude"], hit["latitude"], hit["height_m"]],
            ],
        },
    )
    for p in back.json()["results"]:
        assert abs(p["u"] - 960) < 0.05 and abs(p["v"] - 700) < 0.05
        assert p["in_frame"] and p["visible"]
    fp = client.get(f"{base}/footprint", headers=ADMIN, params=PTZ)
    assert fp.status_code == 200 and fp.json()["geometry"]["type"] == "Polygon"
    assert len(fp.json()["geometry"]["coordinates"][0]) > 50
    props = fp.json()["properties"]
    assert props["azimuth_deg"] == pytest.approx(PTZ["pan"] % 360, abs=0.01)
    assert props["elevation_deg"] == pytest.approx(PTZ["tilt"], abs=0.01)
    assert props["hfov_deg"] == pytest.approx(56.14, abs=0.01)  # 2·atan(960 / 1800)
    ov = client.get(f"{base}/overlay", headers=ADMIN, params=PTZ).json()
    assert ov["items"][0]["kind"] == "licensed_area"
    assert ov["items"][0]["name"] == "<img src=x onerror=alert(1)>"
    lines = ov["items"][0]["polylines"]
    assert lines and all(
        -0.5 <= u <= 1919.5 and -0.5 <= v <= 1079.5 for ln in lines for u, v in ln["points"]
    )
    # pixel (960, 10) sees sky and (960, 700) ground, so the skyline crosses that column between
    sky_v = [v for u, v in ov["skyline"] if abs(u - 960) < 40]
    assert sky_v and all(10 < v < 700 for v in sky_v)
    assert ov["horizon"] and all(len(ln["points"]) > 1 for ln in ov["horizon"])


def test_spatial_bad_input(client: TestClient) -> None:
    cid = _camera(client, with_mine=False)
    base = f"/api/v1/cameras/{cid}"
    client.post(f"{base}/calibrations", headers=ADMIN, json=CAL)
    r = client.post(
        f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700], [2500, 10]]}
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "points", 1]
    r = client.post(
        f"{base}/locate", headers=ADMIN, json={"ptz": {**PTZ, "tilt": -120.0}, "points": [[1, 1]]}
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "ptz", "tilt"]
    r = client.post(
        f"{base}/locate",
        headers={**ADMIN, "Content-Type": "application/json"},
        content=b'{"ptz": {"pan": NaN, "tilt": 0, "zoom": 1}, "points": [[1, 1]]}',
    )
    assert r.status_code == 422
    assert (
        client.get(f"{base}/footprint", headers=ADMIN, params={**PTZ, "zoom": 0}).status_code == 422
    )
    assert (
        client.post(
            "/api/v1/cameras/999/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[1, 1]]}
        ).status_code
        == 404
    )
